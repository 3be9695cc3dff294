"""``positioner hmi``: the plant's web page. ROS-free cores (:mod:`.auth`, :mod:`.model`,
:mod:`.history`), the aiohttp shell (:mod:`.web`) and the rclpy shell (:mod:`.node`)."""
