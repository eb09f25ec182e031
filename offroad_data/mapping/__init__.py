"""Mapping: a drive's messages in, poses and a height map out.

In: the ingest package's messages or KITTI records (``sources``: either as the chain's
drive source). Out: a ``MapResult`` (``build_map``): one record per
LiDAR sweep with its GNSS/IMU prior pose and its ICP-refined pose in the local ENU world,
and the streaming height map of the deskewed, registered clouds; ``write_map`` writes it as
``poses.tum``, ``scans.parquet``, ``heightmap.npz`` and ``map.json``. The stages, in order:
``poses`` (GNSS/IMU/odometry, ``geodesy``), ``deskew``, ``register``, ``heightmap``;
``negobs`` detects negative obstacles in the finished map; ``chain`` composes them.
"""
