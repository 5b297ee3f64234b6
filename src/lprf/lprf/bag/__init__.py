"""rosbag2-compatible MCAP bags: a folder with metadata.yaml and one .mcap file (ros2msg schemas, CDR)."""

from .storage import BagError, BagMessage, BagReader, BagWriter, TopicInfo

__all__ = ["BagError", "BagReader", "BagWriter", "BagMessage", "TopicInfo"]
