<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile: UDP on loopback only, no shared memory. Discovery is unicast to 127.0.0.1, as with
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, so such a process finds and is found by LOCALHOST participants.
  Use it with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (LOCALHOST would add shared memory again) and
  FASTRTPS_DEFAULT_PROFILES_FILE=<this file>, for processes that may be killed with SIGKILL: docs/reliability.md,
  "A participant killed with SIGKILL".
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>loopback_udp</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="loopback_udp" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>loopback_udp</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
    </rtps>
  </participant>
</profiles>
