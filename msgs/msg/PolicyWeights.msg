# Learner -> actors: versioned policy weights, published reliable + transient_local (keep last 1).
uint64 version          # policy version (1 = first weights after initialisation), increasing within one incarnation
string run_id           # run of the learner that produced them (an actor takes weights of its own run only)
uint64 incarnation      # learner start, ms since the epoch: a restarted learner's weights replace the held ones
string algorithm        # algorithm that produced the weights, e.g. dac
string task             # task the policy acts in
uint32 obs_dim          # observation dimension the policy expects
uint32 act_dim          # action dimension the policy produces
string layout           # JSON: [{"name", "shape"}...] of the tensors in data, in order, plus architecture
float32[] data          # all tensors flattened in layout order (little-endian float32, no pickle)
uint64 update_step      # learner update count when these weights were taken
