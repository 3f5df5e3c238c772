"""The run: the training core, the session shared by the in-process trainer and the learner node, the sim loop,
the actor, the evaluation protocol, checkpoints and the dac-train command line."""
