import os
from glob import glob

from setuptools import find_packages, setup

package_name = "human_limits_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["networks/*.npz", "networks/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (os.path.join("share", package_name, "config"), glob("config/*.yaml")),
        (os.path.join("share", package_name, "launch"), glob("launch/*.py")),
    ],
    install_requires=["numpy", "scipy", "numba", "threadpoolctl", "torch", "tqdm", "matplotlib"],
    zip_safe=True,
    maintainer="human_limits maintainers",
    maintainer_email="maintainers@human-limits.dev",
    description="Learned, pose-dependent human joint limits as a ROS 2 node.",
    license="Apache-2.0",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "human_limits_node = human_limits_ros.node:main",
            "human-limits = human_limits_ros.cli:main",
            "human-limits-train = human_limits_ros.training:main",
            "human-limits-eval = human_limits_ros.evaluation:main",
            "human-limits-bench = human_limits_ros.benchmark:main",
        ],
    },
)
