rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  duration:
    nanoseconds: 8750000000
  starting_time:
    nanoseconds_since_epoch: 1000000000000000000
  message_count: 37
  topics_with_message_count:
  - topic_metadata:
      name: /lprf/calibration/collected
      type: lprf_interfaces/msg/CalibrationFrame
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 36
  - topic_metadata:
      name: /lprf/sim/truth
      type: std_msgs/msg/String
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 1
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - sim_calibration_0.mcap
  files:
  - path: sim_calibration_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1000000000000000000
    duration:
      nanoseconds: 8750000000
    message_count: 37
  custom_data: {}
  ros_distro: jazzy
