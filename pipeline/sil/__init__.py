"""Software in the loop: the MuJoCo plant and the dodge node in separate processes over a real
transport (:mod:`pipeline.runtime`), speaking only the ROS 2 topics a lab's robot driver and
tracker would (docs/deploy.md)."""
