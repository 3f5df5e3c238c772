rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 1249950000000
  starting_time:
    nanoseconds_since_epoch: 1797161546367932474
  message_count: 25000
  topics_with_message_count:
  - topic_metadata:
      name: /dac/demonstrations
      type: dac_msgs/msg/Transition
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 25000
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
    message_count: 25000
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - halfcheetah_0.mcap
  files:
  - path: halfcheetah_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1797161546367932474
    duration:
      nanoseconds: 1249950000000
    message_count: 25000
  custom_data:
    task: HalfCheetah-v5
    recorder: scripts/make_demo_bag.py
    commit: d94c3f99f667-dirty
    created: '2026-12-13T11:32:25Z'
    rollout_seed: '0'
    reward_delay: '10'
    policy: stochastic (actions sampled from the policy)
    actor_id: expert
    expert_returns: '[4316.739775, 4226.333969, 4365.387591, 2676.253628, 1781.779697,
      4210.069659, 4406.985466, 4446.017166, 4466.490161, 4304.663764, 4343.384801,
      4530.291546, 4425.236503, 4566.288663, 4555.590855, 4298.752315, 4375.434175,
      4435.412377, 4554.039039, 4314.151815, 4502.305048, 4370.632544, 4363.649782,
      4196.436556, 4605.600566]'
    expert_delayed_returns: '[4316.739775, 4226.333969, 4365.387591, 2676.253628,
      1781.779697, 4210.069659, 4406.985466, 4446.017166, 4466.490161, 4304.663764,
      4343.384801, 4530.291546, 4425.236503, 4566.288663, 4555.590855, 4298.752315,
      4375.434175, 4435.412377, 4554.039039, 4314.151815, 4502.305048, 4370.632544,
      4363.649782, 4196.436556, 4605.600566]'
    trajectory_lengths: '[1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000,
      1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000, 1000,
      1000, 1000]'
    table1_demo_quality: '4478.0'
    expert_checkpoint: bags/experts/HalfCheetah-v5/best
    expert_algorithm: sac
    expert_seed: '0'
    checkpoint_step: '60000'
    checkpoint_update_step: '55001'
    expert_hidden: '[128, 128]'
    expert_commit: f3422ad16f78-dirty
    expert_evaluated_return: '4523.07593219408'
    trajectories: '25'
    transitions: '25000'
    obs_dim: '17'
    act_dim: '6'
    mean_return: '4225.51709853788'
  ros_distro: jazzy
