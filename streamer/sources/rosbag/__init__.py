"""ROS bags as a source, read with `rosbags` (no ROS installation): a ROS 1 `.bag` file or a ROS 2 bag
folder (sqlite3 or MCAP). docs/formats.md, "ROS bags", describes the topics, roles and poses.

    sequence.py   RosbagSequence: topics by role, pairing, poses, frames on demand
    messages.py   header stamps read in place; Image / CompressedImage → RGB and depth (m)
    tf.py         /tf and /tf_static as a tree of timed edges, interpolated and composed
"""

from streamer.sources.rosbag.messages import decode_colour, decode_depth
from streamer.sources.rosbag.sequence import RosbagSequence, is_rosbag2_folder, parse_tf_chain, parse_topics
from streamer.sources.rosbag.tf import TfTree, interpolate

__all__ = ["RosbagSequence", "TfTree", "decode_colour", "decode_depth", "interpolate", "is_rosbag2_folder",
           "parse_tf_chain", "parse_topics"]
