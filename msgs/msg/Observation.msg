# Sim -> actor: the state the actor must act in.
uint64 seq              # sequence number of this request; the matching Action carries the same seq
string actor_id         # actor that must answer
int64 episode_id        # episode counter of the sim (training and evaluation episodes share it)
uint32 step             # step index inside the episode
uint64 env_step         # total training environment steps taken so far
uint64 min_policy_version # the actor must hold at least this policy version before acting (lockstep: every step; free-running: the final evaluation, else 0)
bool evaluation         # true: act deterministically (evaluation episode)
bool warmup             # true: act uniformly at random (warm-up steps before training)
float32[] obs           # observation s_t
std_msgs/Header header  # stamp of obs (the robot's observation stamp; in the sim, its simulated time)
