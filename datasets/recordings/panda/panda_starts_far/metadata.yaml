rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 7000000000
  files:
  - duration:
      nanoseconds: 7000000000
    message_count: 8
    path: panda_starts_far.mcap
    starting_time:
      nanoseconds_since_epoch: 1709295300000000000
  message_count: 8
  relative_file_paths:
  - panda_starts_far.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1709295300000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 8
    topic_metadata:
      name: /joint_states
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  version: 9
