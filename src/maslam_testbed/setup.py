from setuptools import setup

package_name = "maslam_testbed"

setup(
    name=package_name,
    version="0.1.0",
    packages=[package_name, package_name + ".ros"],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    tests_require=["pytest"],
    zip_safe=True,
    maintainer="MASLAM maintainers",
    maintainer_email="maintainers@maslam.org",
    description="MASLAM testbed: the true world, turn moderation, noisy motion and sensing.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "testbed = maslam_testbed.ros.node:main",
            "maslam = maslam_testbed.cli:main",
            "recorder = maslam_testbed.ros.recorder:main",
        ],
    },
)
