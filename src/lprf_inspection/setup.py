from setuptools import find_packages, setup

package_name = "lprf_inspection"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={"": ["*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="lprf developers",
    maintainer_email="lprf@example.org",
    description="Inspection of scans: precision evaluation against known artifacts, its reports, the Evaluate service.",
    license="Apache-2.0",
    entry_points={"console_scripts": ["inspection_node = lprf_inspection.node:main"]},
)
