"""The dodge controller, shared by the simulation and the ROS 2 node (see :mod:`pipeline.controller.api`)."""
