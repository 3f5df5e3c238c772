# Transitions of one actor in one message, column by column (free-running sims, on /dac/transition_batches):
# row i of every column is transition i, in seq order; the float32[] columns hold the rows one after another
# (obs: n * obs_dim values). Each row is one dac_msgs/Transition (msg/Transition.msg gives the fields' meaning;
# the columns follow dac_ros.types.TRANSITION_WIRE: a string field is one value for the whole batch, any other
# field one value per row). Lockstep, demonstrations and bags stay one Transition per message.
uint64[] seq
string actor_id
int64[] episode_id
uint32[] step
uint64[] policy_version
string task
float32[] obs
float32[] action
float32[] reward
float32[] true_reward
float32[] next_obs
bool[] terminated
bool[] truncated
std_msgs/Header[] header
