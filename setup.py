"""pip's view of the package, for the venv of the README's two commands (scripts/setup.sh installs it editable).

colcon builds the same package from CMakeLists.txt (ament_cmake: the interfaces, this Python package and
its console scripts); this file serves pip only. The dependencies agree with package.xml and
requirements.txt (test/test_packaging.py); the console scripts are setup.cfg's.
"""

from setuptools import find_packages, setup

setup(
    name="human_limits_ros",
    version="0.1.0",
    packages=find_packages(include=["human_limits_ros", "human_limits_ros.*"]),
    package_data={
        "human_limits_ros": [
            *("networks/*.npz", "networks/*.json", "networks/*.csv", "networks/*.md"),
            # the paper's formulation, which the evaluation report sets beside the shipped networks
            *("networks/paper/*.npz", "networks/paper/*.json", "networks/paper/*.csv", "networks/paper/*.md"),
        ]
    },
    install_requires=[
        "numpy", "scipy", "numba", "threadpoolctl", "torch", "tqdm", "matplotlib", "pyyaml", "pin", "dartpy",
        "rosbags",
    ],
    extras_require={"test": ["pytest", "pytest-timeout", "hypothesis", "xacro", "ruff", "colcon-common-extensions"]},
    zip_safe=False,
    maintainer="human_limits maintainers",
    maintainer_email="maintainers@human-limits.dev",
    description="Learned, pose-dependent human joint limits for ROS 2.",
    license="Apache-2.0",
)
