"""Message sources: streams of skyscout messages from recordings (ROS 2 bags) and live sensors."""
