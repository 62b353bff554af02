rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 990000000
  files:
  - duration:
      nanoseconds: 990000000
    message_count: 120
    path: rosbags_bag.mcap
    starting_time:
      nanoseconds_since_epoch: 1692117187000000123
  message_count: 120
  relative_file_paths:
  - rosbags_bag.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1692117187000000123
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 100
    topic_metadata:
      name: /odom
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: 
        RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  - message_count: 20
    topic_metadata:
      name: /cmd
      offered_qos_profiles: []
      serialization_format: cdr
      type: ackermann_msgs/msg/AckermannDriveStamped
      type_description_hash: 
        RIHS01_48ca7612a08d3bb72744fd98b71b7cf2ea24c6ad50fa4e1aa0bbad963c90d8cf
  version: 9
