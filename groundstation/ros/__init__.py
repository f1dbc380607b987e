"""ROS bags in and out, with `rosbags` (pure Python, no ROS install): `pip install 'groundstation[ros]'`.

- `names.py`: the REP-105 frame ids, the joint names and the table of exported topics and types.
- `types.py`: the ROS 1 (Noetic) and ROS 2 (Humble) type stores, with the few message types
  the stores lack (`tf2_msgs/TFMessage` for ROS 1, `mavros_msgs/State`).
- `export.py`: a recorded MCAP log -> a ROS 1 `.bag` or a ROS 2 bag folder (MCAP storage, CDR).
- `bag_in.py`: a ROS bag read as the records our MCAP reader yields (`recording.reader.LogRecord`),
  so `report`, `replay` and `export` work on a lab's bags unchanged; `topic_map.py` its
  `--topic-map FILE.toml`.
"""
