"""The ROS 2 side of deployment: messages, transports, the node and its watchdogs, the live view and session recording."""
