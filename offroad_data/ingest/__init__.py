"""Ingest: bags in, typed messages out.

In: ROS1 ``.bag`` files (one drive, or the parts of a split one) or a ROS2 bag folder
(sqlite3 or mcap), or a KITTI raw drive folder (``kitti``: scans, OXTS records, calibration).
Out: the topics found by type (``find_topics``), decoded LiDAR sweeps
(``scan.Scan``: points, per-point times and rings), GNSS, IMU, odometry and ``/tf_static``
messages with their index and bag time, sensor extrinsics (``Extrinsic``, from /tf_static or
a calibration file), and a bag's summary for ``offroad-data inspect BAG``. Bad input is an
``OffroadDataError`` naming the bag, topic and message.
"""
