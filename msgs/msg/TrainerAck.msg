# Learner -> sim: transition seq has been consumed and its K updates are done (lockstep), or (nack) the
# learner's position for this actor: it needs seq next_seq next (docs/ros.md, "Faults and restarts").
string run_id           # run of the learner (a sim takes acks of its own run only)
uint64 incarnation      # learner start, ms since the epoch: a larger one means the learner restarted
string actor_id         # actor whose transition was consumed
uint64 seq              # transition seq consumed (nack: the last one accepted, or 0)
bool nack               # true: not an ack; re-send from next_seq (the learner lacks it)
int64 next_seq          # the seq the learner needs next from this actor
int64 durable_seq       # transitions up to this seq are in the learner's checkpoint (the sim may forget them); -1 none
int64 durable_eval_step # evaluations up to this env step are in the learner's checkpoint; -1 none
uint64 env_step         # transitions consumed so far by the learner, from all actors
uint64 update_step      # learner update count after the updates
uint64 policy_version   # lockstep: policy version the actor must use for the next step; free-running: the current one once no update is due, else 0
