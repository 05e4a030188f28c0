from setuptools import setup

package_name = "maslam_robot"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name, package_name + ".ros"],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="MASLAM maintainers",
    maintainer_email="maintainers@maslam.org",
    description="EKF-SLAM robot of MASLAM: filter, map fusion, exploration, slam_robot node.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "slam_robot = maslam_robot.ros.node:main",
        ],
    },
)
