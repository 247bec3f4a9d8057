"""ERA controllers: policies, batched evaluation and the ``era`` command line (no ROS imports here)."""
