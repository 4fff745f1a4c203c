rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 16600000000
  files:
  - duration:
      nanoseconds: 16600000000
    message_count: 153
    path: trial_1.mcap
    starting_time:
      nanoseconds_since_epoch: 11600000000
  message_count: 153
  relative_file_paths:
  - trial_1.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 11600000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1
    topic_metadata:
      name: /object/shape
      offered_qos_profiles: []
      serialization_format: cdr
      type: push_interfaces/msg/ObjectShape
      type_description_hash: 
        RIHS01_dba9f52afc69d57e61db3a062a6da8035a70db865428e500715669adafbc1968
  - message_count: 76
    topic_metadata:
      name: /finger/pose
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  - message_count: 76
    topic_metadata:
      name: /object/pose
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/PoseStamped
      type_description_hash: 
        RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
  version: 9
