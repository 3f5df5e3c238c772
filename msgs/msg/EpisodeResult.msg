# Sim -> anyone: one finished episode.
string actor_id         # actor/sim pair that ran it
int64 episode_id        # episode counter
uint64 env_step         # training environment steps taken when the episode ended
bool evaluation         # true for an evaluation episode (deterministic policy, separate env)
uint64 policy_version   # policy version used for the last action
float64 true_return     # undelayed return (the paper's reported metric)
float64 delayed_return  # sum of the delayed rewards the learner saw
uint32 length           # number of steps
