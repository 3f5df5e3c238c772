# Learner -> sim (lockstep): transition seq has been consumed and its K updates are done.
string actor_id         # actor whose transition was consumed
uint64 seq              # transition seq consumed
uint64 env_step         # transitions consumed so far by the learner, from all actors
uint64 update_step      # learner update count after the updates
uint64 policy_version   # policy version the actor must use for the next step
