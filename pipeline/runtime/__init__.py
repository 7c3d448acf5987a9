"""The ROS 2 side of deployment: messages (CDR with rosbags' stock definitions), transports (Zenoh
as rmw_zenoh writes it, DDS as ROS 2 names it, an in-process bus for tests), the node that answers
every joint state with one command with its watchdogs, the live view and session recording.
Layer L3: never imports ``pipeline.sim``."""
