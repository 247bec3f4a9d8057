from setuptools import find_packages, setup

package_name = "era_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["data/*.yaml", "data/*.xml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ERA control team",
    maintainer_email="era@example.invalid",
    description="ERA simulator core, Gymnasium environment and ROS 2 sim nodes",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = era_sim.sim_node:main",
            "record_node = era_sim.record_node:main",
        ],
    },
)
