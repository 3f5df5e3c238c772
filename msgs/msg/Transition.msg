# One environment step as seen by the learner (also used for demonstrations on /dac/demonstrations).
uint64 seq              # per-actor sequence number, starts at 0 and increases by one per message
string actor_id         # which actor/sim pair produced this step
int64 episode_id        # per-actor episode counter
uint32 step             # step index inside the episode (0 = first action of the episode)
uint64 policy_version   # version of the policy weights that chose the action (0 = random warm-up)
string task             # task name, e.g. Hopper-v5
float32[] obs           # observation s_t
float32[] action        # action a_t in the environment's action space
float32 reward          # delayed (sparse) reward paid at this step; 0 inside a window
float32 true_reward     # undelayed environment reward (for reporting only; learners must not use it)
float32[] next_obs      # observation s_{t+1} (the true final observation on termination/truncation)
bool terminated         # s_{t+1} is terminal (no bootstrapping)
bool truncated          # the episode was cut by the time limit (bootstrapping allowed)
std_msgs/Header header  # stamp of s_t (robot: its observation stamp; sim: simulated time); last: older bags keep their offsets
