rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 330780000000
  starting_time:
    nanoseconds_since_epoch: 1797195402061904791
  message_count: 22053
  topics_with_message_count:
  - topic_metadata:
      name: /dac/demonstrations
      type: dac_msgs/msg/Transition
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 22053
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_582f69a8b439090309ef689e28ef201c5ae5b548a59f1e23793d6a02f585da79
    message_count: 22053
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - humanoid_0.mcap
  files:
  - path: humanoid_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1797195402061904791
    duration:
      nanoseconds: 330780000000
    message_count: 22053
  custom_data:
    task: Humanoid-v5
    recorder: scripts/make_demo_bag.py
    commit: a82927f07bf9-dirty
    created: '2026-12-13T20:56:41Z'
    rollout_seed: '0'
    reward_delay: '10'
    policy: stochastic (actions sampled from the policy)
    actor_id: expert
    expert_returns: '[5115.437463, 5149.177162, 901.620044, 2701.57975, 5127.047395,
      4989.531302, 5072.137629, 5093.716718, 5115.616951, 5131.530355, 4821.708833,
      5034.782354, 4997.054377, 5162.656718, 5171.97323, 5123.956293, 5063.072103,
      5024.61112, 5162.063569, 806.058089, 5128.848109, 5091.314496, 5145.152822,
      5068.984078, 584.009423]'
    expert_delayed_returns: '[5115.437463, 5149.177162, 901.620044, 2701.57975, 5127.047395,
      4989.531302, 5072.137629, 5093.716718, 5115.616951, 5131.530355, 4821.708833,
      5034.782354, 4997.054377, 5162.656718, 5171.97323, 5123.956293, 5063.072103,
      5024.61112, 5162.063569, 806.058089, 5128.848109, 5091.314496, 5145.152822,
      5068.984078, 584.009423]'
    trajectory_lengths: '[1000, 1000, 187, 556, 1000, 1000, 1000, 1000, 1000, 1000,
      1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 179, 1000, 1000, 1000,
      1000, 131]'
    table1_demo_quality: '4647.0'
    expert_checkpoint: bags/experts/Humanoid-v5/best
    expert_algorithm: sac
    expert_seed: '0'
    checkpoint_step: '340000'
    checkpoint_update_step: '335001'
    expert_hidden: '[256, 256]'
    expert_commit: a82927f07bf9
    expert_evaluated_return: '4400.834355248792'
    trajectories: '25'
    transitions: '22053'
    obs_dim: '348'
    act_dim: '17'
    mean_return: '4471.345615257919'
  ros_distro: jazzy
