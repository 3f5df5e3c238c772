"""dac_ros: Demonstration Actor Critic (DAC) and its baselines, as a library that knows nothing of ROS.

The ROS 2 shells live in `dac_ros.ros` (launcher, bag CLI), `sim_node` and `learner_node`.
"""

from dac_ros import mkl as _mkl

__version__ = "0.1.0"

_mkl.apply_environment()  # DAC_MKL_DISPATCH, before anything here multiplies a matrix (dac_ros/mkl.py)
