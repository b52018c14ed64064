"""ament_python setup for cartpole_ros.

Installs the same way under colcon (``colcon build``) and pip (``pip install -e .``).
Under pip, ``python -m cartpole_ros.core.ament_env --prefix .venv`` adds the ament index
marker, share/ files and lib/cartpole_ros/ executables that ``ros2 run`` looks for.
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "cartpole_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    description="ROS 2 emulator of a cart-inverted-pendulum rig (plant, observer, LQR controller)",
    license="Apache-2.0",
    maintainer="cartpole_ros maintainers",
    maintainer_email="maintainers@example.com",
    python_requires=">=3.11",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.xml"))),
        # rig profiles (cartpole_ros.core.rigs finds them in share/cartpole_ros/config/rigs)
        (f"share/{PACKAGE}/config/rigs", sorted(glob("config/rigs/*.yaml"))),
        (f"share/{PACKAGE}/urdf", sorted(glob("urdf/*.urdf"))),
        (f"share/{PACKAGE}/foxglove", sorted(glob("foxglove/*.json"))),
    ],
    # ROS client libraries (rclpy, message packages) are deliberately absent: colcon users
    # get them from the ROS distribution, venv users from requirements.txt.
    install_requires=[
        "numpy",
        "scipy",
        "control",
        "rosbags",
        "pyyaml",
        "matplotlib",
        "pillow",
        "foxglove-sdk",
        "dask",
        "distributed",
        "pyserial",
        "psutil",
    ],
    zip_safe=True,
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "cartpole = cartpole_ros.cli.main:main",
            "plant_node = cartpole_ros.ros.nodes.plant_node:main",
            "observer_node = cartpole_ros.ros.nodes.observer_node:main",
            "controller_node = cartpole_ros.ros.nodes.controller_node:main",
        ],
    },
)
