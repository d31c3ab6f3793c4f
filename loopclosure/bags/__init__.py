"""ROS 1 and ROS 2 bags, read and written with ``rosbags`` (no ROS installation needed).

``reader.BagReader`` streams a bag's messages topic by topic (a truncated or unindexed bag is
read as far as it goes, by ``salvage``); ``decode`` turns messages into images, point clouds,
intrinsics and stamps; ``encode`` and ``writer`` make messages and write bags of each format.
"""
