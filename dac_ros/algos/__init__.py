"""Algorithm registry: every entry follows the contract of `dac_ros.algos.base.Algorithm`. Its config class
(`config_cls`) is `dac_ros.config.CONFIGS[name]`: the algorithms refer to their configs, the configs know
nothing of the algorithms (tests/test_config.py checks that both registries agree)."""

from dac_ros.algos.base import Algorithm
from dac_ros.algos.dac import DAC, DACPlus
from dac_ros.algos.ddpgfd import DDPGfD
from dac_ros.algos.gail import GAIL
from dac_ros.algos.pofd import POfD, POfDBC
from dac_ros.algos.rlpd import RLPD
from dac_ros.algos.sac import SAC

ALGORITHMS: dict[str, type[Algorithm]] = {"dac": DAC, "dac_plus": DACPlus, "sac": SAC}
ALGORITHMS.update({"gail": GAIL, "pofd": POfD, "pofd_bc": POfDBC, "ddpgfd": DDPGfD, "rlpd": RLPD})

__all__ = ["ALGORITHMS", "Algorithm", "DAC", "DACPlus", "SAC", "GAIL", "POfD", "POfDBC", "DDPGfD", "RLPD"]
