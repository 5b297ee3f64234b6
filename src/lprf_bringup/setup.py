from setuptools import find_packages, setup

package_name = "lprf_bringup"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={"": ["profiles/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", ["config/lprf.rviz"]),
        ("share/" + package_name + "/launch", ["launch/lprf.launch.py"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="lprf developers",
    maintainer_email="lprf@example.org",
    description="Bringing the lprf node set up: lprf up, its profiles, the launch file, the demo, RViz, the live view.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["lprf_live_view = lprf_bringup.live_view:main"]},
)
