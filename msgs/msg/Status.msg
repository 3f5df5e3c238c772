# Any node -> /dac/status: health and counters.
string node             # node name
string run_id           # run id of the node ("" when not given)
uint64 incarnation      # learner: its start, ms since the epoch (0 for the other nodes)
string state            # e.g. warmup, training, evaluating, done, error
uint64 env_step         # environment steps seen by this node
uint64 update_step      # learner updates performed
uint64 policy_version   # latest policy version produced or held
uint64 replay_size      # transitions in the replay buffer (learner)
uint64 demo_size        # demonstration transitions accepted (learner)
uint64 received         # messages received
uint64 accepted         # messages accepted
uint64 rejected         # messages rejected (sum of the reasons below)
uint64 rejected_shape   # wrong dimensions
uint64 rejected_nonfinite # NaN or Inf values
uint64 rejected_task    # message for another task / architecture
uint64 duplicates       # sequence numbers already seen
uint64 rejected_peer    # from a peer not of this run, or outside a plausible seq/version window
uint64 gaps             # sequence numbers skipped (lost messages)
uint64 last_seq         # last accepted sequence number (learner: per-actor transition seq)
string last_error       # most recent rejection reason ("" when none)
