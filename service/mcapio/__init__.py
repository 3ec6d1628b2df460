"""The one adapter around the `mcap` library and its decoder packages.

Nothing outside this package imports `mcap`, `mcap_ros1`, `mcap_ros2` or `mcap_protobuf`.
"""
