"""The ROS 2 runtime: messages (CDR with rosbags' stock definitions), transports (Zenoh as
rmw_zenoh writes it, DDS as ROS 2 names it, an in-process bus for tests) and the node that answers
every joint state with one command, with its watchdogs. Layer L3: never imports ``pipeline.sim``."""
