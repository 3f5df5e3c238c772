# Actor -> sim: the action for one Observation.
uint64 seq              # seq of the Observation this answers
string actor_id         # actor that answered
int64 episode_id        # episode of the Observation
uint64 policy_version   # version of the weights used (0 = random warm-up)
bool deterministic      # true when the mean action of the policy was used
float32[] action        # action in the environment's action space
std_msgs/Header header  # the header of the Observation this answers (its stamp: when the observation was taken)
