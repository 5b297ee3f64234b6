rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  duration:
    nanoseconds: 2540000000
  starting_time:
    nanoseconds_since_epoch: 999999999980000000
  message_count: 180
  topics_with_message_count:
  - topic_metadata:
      name: /lprf/laser_line
      type: lprf_interfaces/msg/LaserLine
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 36
  - topic_metadata:
      name: /lprf/table/state
      type: lprf_interfaces/msg/TableState
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 108
  - topic_metadata:
      name: /lprf/sim/truth
      type: std_msgs/msg/String
      serialization_format: cdr
      offered_qos_profiles: "- history: 1\n  depth: 10\n  reliability: 1\n  durability:\
        \ 2\n  deadline: &id001\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\
        \ *id001\n  liveliness: 1\n  liveliness_lease_duration: *id001\n  avoid_ros_namespace_conventions:\
        \ false\n"
      type_description_hash: ''
    message_count: 36
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - sim_cube_lines_0.mcap
  files:
  - path: sim_cube_lines_0.mcap
    starting_time:
      nanoseconds_since_epoch: 999999999980000000
    duration:
      nanoseconds: 2540000000
    message_count: 180
  custom_data: {}
  ros_distro: jazzy
