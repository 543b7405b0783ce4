cmake_minimum_required(VERSION 3.8)
project(human_limits_ros)

# One ROS 2 package: the message and service types (rosidl) and the hand-written Python package of the
# same name. In Jazzy, ament_python_install_package(${PROJECT_NAME}) after rosidl_generate_interfaces()
# fails at configure time (rosidl_python#141), so the Python package is installed as a directory beside
# the generated msg/ and srv/ modules (docs/packaging.md).
option(HUMAN_LIMITS_INSTALL_PYTHON
  "Install the Python package and its console scripts. OFF for the venv of scripts/setup.sh, where pip \
installs the repository's package editable and only the interfaces come from this build."
  ON)

find_package(ament_cmake REQUIRED)
find_package(ament_cmake_python REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/LimbCheck.msg"
  "msg/BodyLimits.msg"
  "srv/CheckPose.srv"
  "srv/CheckBatch.srv"
  "srv/ProjectPose.srv"
  "srv/SolveIK.srv"
  DEPENDENCIES geometry_msgs sensor_msgs std_msgs
)
ament_export_dependencies(rosidl_default_runtime)

install(DIRECTORY config launch DESTINATION share/${PROJECT_NAME})

set(_python_dir "\$ENV{DESTDIR}${CMAKE_INSTALL_PREFIX}/${PYTHON_INSTALL_DIR}")
if(HUMAN_LIMITS_INSTALL_PYTHON)
  # Installed after rosidl's files, so this package's __init__.py replaces the generator's empty one.
  install(DIRECTORY ${PROJECT_NAME}/ DESTINATION ${PYTHON_INSTALL_DIR}/${PROJECT_NAME}
    PATTERN "__pycache__" EXCLUDE
    PATTERN "*.pyc" EXCLUDE)

  # The console scripts of setup.cfg (their one list), as executables in lib/${PROJECT_NAME}: ros2 run finds
  # them there.
  file(STRINGS setup.cfg _console_scripts REGEX "^[ \t]+[A-Za-z0-9_-]+ = [A-Za-z0-9_.]+:[A-Za-z0-9_]+$")
  foreach(_line IN LISTS _console_scripts)
    string(REGEX MATCH "([A-Za-z0-9_-]+) = ([A-Za-z0-9_.]+):([A-Za-z0-9_]+)" _ "${_line}")
    set(_script "${CMAKE_CURRENT_BINARY_DIR}/console_scripts/${CMAKE_MATCH_1}")
    file(WRITE "${_script}"
      "#!${Python3_EXECUTABLE}\n"
      "# Console script ${CMAKE_MATCH_1} of setup.cfg, written by CMakeLists.txt.\n"
      "import sys\n\n"
      "from ${CMAKE_MATCH_2} import ${CMAKE_MATCH_3}\n\n"
      "if __name__ == \"__main__\":  # multiprocessing's spawn imports it again as __mp_main__\n"
      "    sys.exit(${CMAKE_MATCH_3}())\n")
    install(PROGRAMS "${_script}" DESTINATION lib/${PROJECT_NAME})
  endforeach()

  # numba compiles the kernels on first use, ~30 s; done here, its cache lands beside the installed sources
  # and the node's first start needs no compilation (docs/packaging.md).
  install(CODE "
    message(STATUS \"Compiling the numba kernels of ${PROJECT_NAME}\")
    execute_process(
      COMMAND \"${CMAKE_COMMAND}\" -E env \"PYTHONPATH=${_python_dir}:\$ENV{PYTHONPATH}\"
              \"${Python3_EXECUTABLE}\" -m ${PROJECT_NAME}.precompile
      WORKING_DIRECTORY \"${_python_dir}\"
      RESULT_VARIABLE _precompiled)
    if(NOT _precompiled EQUAL 0)
      message(WARNING \"${PROJECT_NAME}: compiling the numba kernels failed; they compile on first use instead\")
    endif()")
else()
  # The venv: the generated msg/ and srv/ join the editable package as a portion of it (its __init__.py
  # extends __path__). The generator's own __init__.py and egg-info would shadow the editable install.
  install(CODE "
    file(REMOVE \"${_python_dir}/${PROJECT_NAME}/__init__.py\")
    file(GLOB _generated_egg_info \"${_python_dir}/${PROJECT_NAME}-*.egg-info\")
    file(REMOVE_RECURSE \${_generated_egg_info})")
endif()

ament_package()
