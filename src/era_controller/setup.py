from glob import glob

from setuptools import find_packages, setup

package_name = "era_controller"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["pretrained/*.json", "pretrained/*.safetensors"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="ERA control team",
    maintainer_email="era@example.invalid",
    description="ERA controllers, policy and trainer nodes, and the era command line",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "era = era_controller.cli:main",
            "policy_node = era_controller.policy_node:main",
            "trainer_node = era_controller.trainer_node:main",
            "closed_loop = era_controller.loop:main",
        ],
        # policy specs beyond the registry's names (era_controller.policies)
        "era_controller.policy_specs": [
            "artifact = era_controller.artifacts:resolve_spec",
            "peer = era_controller.peers.common:resolve_peer_spec",
        ],
        # artifact formats (era_controller.artifacts): format name = module:ArtifactFormat
        "era_controller.artifact_formats": [
            "era-wolpertinger = era_controller.learning.checkpoint:WOLPERTINGER",
            "era-peer = era_controller.peers.common:PEER",
            "era-sb3 = era_controller.sb3_artifact:SB3_FORMAT",
            "era-hybrid = era_controller.learning.hybrid:HYBRID",
        ],
    },
)
