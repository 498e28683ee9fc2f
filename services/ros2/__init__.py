"""ROS 2 robots over rmw_zenoh: the wire format (``wire``) and the bridge service (``bridge``)."""
