rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 165008000000
  starting_time:
    nanoseconds_since_epoch: 1797173119340062709
  message_count: 20627
  topics_with_message_count:
  - topic_metadata:
      name: /dac/demonstrations
      type: dac_msgs/msg/Transition
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 20627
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
    message_count: 20627
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - walker2d_0.mcap
  files:
  - path: walker2d_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1797173119340062709
    duration:
      nanoseconds: 165008000000
    message_count: 20627
  custom_data:
    task: Walker2d-v5
    recorder: scripts/make_demo_bag.py
    commit: 41f1e0afbbbe
    created: '2026-12-13T14:45:19Z'
    rollout_seed: '0'
    reward_delay: '10'
    policy: stochastic (actions sampled from the policy)
    actor_id: expert
    expert_returns: '[1196.324154, 1354.414044, 2933.512925, 2884.125597, 2959.728225,
      1022.460763, 2564.506094, 2603.318804, 2835.715596, 2645.203302, 3017.579019,
      2168.147257, 979.399688, 2824.016859, 2939.787898, 604.280978, 2938.619141,
      2880.173195, 704.509225, 2931.378397, 2939.378886, 2629.76292, 2659.720018,
      2984.741988, 2983.704027]'
    expert_delayed_returns: '[1196.324154, 1354.414044, 2933.512925, 2884.125597,
      2959.728225, 1022.460763, 2564.506094, 2603.318804, 2835.715596, 2645.203302,
      3017.579019, 2168.147257, 979.399688, 2824.016859, 2939.787898, 604.280978,
      2938.619141, 2880.173195, 704.509225, 2931.378397, 2939.378886, 2629.76292,
      2659.720018, 2984.741988, 2983.704027]'
    trajectory_lengths: '[431, 453, 1000, 1000, 1000, 376, 1000, 1000, 1000, 855,
      1000, 745, 353, 1000, 1000, 234, 1000, 1000, 258, 1000, 1000, 1000, 922, 1000,
      1000]'
    table1_demo_quality: '2431.0'
    expert_checkpoint: bags/experts/Walker2d-v5/best
    expert_algorithm: sac
    expert_seed: '0'
    checkpoint_step: '240000'
    checkpoint_update_step: '235001'
    expert_hidden: '[128, 128]'
    expert_commit: 41f1e0afbbbe
    expert_evaluated_return: '2441.551791540186'
    trajectories: '25'
    transitions: '20627'
    obs_dim: '17'
    act_dim: '6'
    mean_return: '2367.380360005745'
  ros_distro: jazzy
