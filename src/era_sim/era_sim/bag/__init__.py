"""rosbag2 bags of ERA runs, without ROS: writing (for record_node) and reading.

Writing uses rosbags' storage plugins (MCAP or sqlite3) and a rosbags
typestore (``Stores.ROS2_KILTED`` plus the installed era_msgs ``.msg`` files),
and writes metadata.yaml in rosbag2 format version 9 (``ros2 bag info`` reads
it). MCAP channels embed their schema as a ``ros2msg`` definition, so the
``mcap`` library + ``mcap_ros2`` decoder (or Foxglove) decode era_msgs without
this workspace.

Layout (like ``ros2 bag record``): one bag folder ``NAME/`` with
``metadata.yaml`` and the storage files ``NAME_0.mcap``, ``NAME_1.mcap``, ...
(``.db3`` for sqlite3), split by size or by episodes. A recorder killed with
SIGKILL leaves a bag that every reader opens (up to its last flush), and
:func:`reindex` (``era bag reindex``) recovers one killed inside a flush.

One module per job, everything re-exported here (``from era_sim.bag import ...``):

- :mod:`era_sim.bag.common`: :class:`BagError`, the constants, the typestore,
  :func:`make_qos`, and :func:`rosbag2_metadata`, the one builder of
  metadata.yaml (for the writer and the recovery alike);
- :mod:`era_sim.bag.storage`: the MCAP and sqlite3 storage files, indexed /
  committed at every flush;
- :mod:`era_sim.bag.writer`: :class:`BagWriter` (splits, flushes, crash safety)
  and the bag's name (:func:`new_bag_path`);
- :mod:`era_sim.bag.reader`: :func:`open_bags` / :func:`iter_messages`
  (deserialized with the typestore), :func:`read_transitions` (numpy arrays for
  learners), :func:`episode_table`, :func:`bag_info`;
- :mod:`era_sim.bag.recovery`: :func:`reindex`.

Everything that is not a usable ERA bag is refused with :class:`BagError` (a
ValueError) that says why.
"""

from .common import (EPISODE_TYPE, ERA_TYPES, OUTCOME_NAMES, ROS_DISTRO, STORAGES, TRANSITION_TYPE, VERSION,
                     BagError, FileStats, PathLike, TopicStats, dump_yaml, era_msgs_dir, make_qos, normalize_type,
                     qos_yaml, rosbag2_metadata, typestore, write_atomic)
from .reader import BagMessage, bag_info, episode_table, find_bags, iter_messages, open_bags, read_transitions
from .recovery import reindex
from .storage import make_connection, mcap_file_class, sqlite_file_class
from .writer import BagWriter, TopicCounter, default_bag_name, new_bag_path

__all__ = [
    # common
    "STORAGES", "ERA_TYPES", "TRANSITION_TYPE", "EPISODE_TYPE", "OUTCOME_NAMES", "ROS_DISTRO", "VERSION",
    "PathLike", "BagError", "era_msgs_dir", "typestore", "normalize_type", "make_qos", "qos_yaml",
    "FileStats", "TopicStats", "rosbag2_metadata", "dump_yaml", "write_atomic",
    # storage
    "mcap_file_class", "sqlite_file_class", "make_connection",
    # writer
    "default_bag_name", "new_bag_path", "TopicCounter", "BagWriter",
    # reader
    "find_bags", "open_bags", "BagMessage", "iter_messages", "read_transitions", "episode_table", "bag_info",
    # recovery
    "reindex",
]
