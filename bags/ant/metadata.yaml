rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 1044450000000
  starting_time:
    nanoseconds_since_epoch: 1797193610068306827
  message_count: 20890
  topics_with_message_count:
  - topic_metadata:
      name: /dac/demonstrations
      type: dac_msgs/msg/Transition
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 20890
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
    message_count: 20890
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - ant_0.mcap
  files:
  - path: ant_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1797193610068306827
    duration:
      nanoseconds: 1044450000000
    message_count: 20890
  custom_data:
    task: Ant-v5
    recorder: scripts/make_demo_bag.py
    commit: 9bd83825df0c
    created: '2026-12-13T20:26:49Z'
    rollout_seed: '0'
    reward_delay: '10'
    policy: stochastic (actions sampled from the policy)
    actor_id: expert
    expert_returns: '[2163.026012, 958.727788, 282.845698, 1041.939251, 2272.675452,
      2509.461587, 1511.292383, 2731.165046, 713.665243, 1148.90318, 2721.734367,
      1122.823471, 2439.422647, 2593.521881, 549.716093, 2373.818459, 2522.904683,
      754.800001, 2400.415395, 2612.214763, 1963.13237, 400.427842, 2541.922656, 2402.465487,
      2309.627138]'
    expert_delayed_returns: '[2163.026012, 958.727788, 282.845698, 1041.939251, 2272.675452,
      2509.461587, 1511.292383, 2731.165046, 713.665243, 1148.90318, 2721.734367,
      1122.823471, 2439.422647, 2593.521881, 549.716093, 2373.818459, 2522.904683,
      754.800001, 2400.415395, 2612.214763, 1963.13237, 400.427842, 2541.922656, 2402.465487,
      2309.627138]'
    trajectory_lengths: '[792, 399, 147, 1000, 1000, 1000, 609, 1000, 1000, 1000,
      1000, 478, 1000, 1000, 245, 959, 1000, 330, 985, 1000, 1000, 1000, 1000, 946,
      1000]'
    table1_demo_quality: '1923.0'
    expert_checkpoint: bags/experts/Ant-v5/best
    expert_algorithm: sac
    expert_seed: '0'
    checkpoint_step: '460000'
    checkpoint_update_step: '455001'
    expert_hidden: '[128, 128]'
    expert_commit: 9bd83825df0c
    expert_evaluated_return: '1628.9289420519349'
    trajectories: '25'
    transitions: '20890'
    obs_dim: '105'
    act_dim: '8'
    mean_return: '1801.7059557454068'
  ros_distro: jazzy
