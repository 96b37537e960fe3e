"""serlfd: reproduce SERLfD (AAAI 2024) with tracked, seeded runs.

Importing the package registers the four domains with gymnasium, as gymnasium env packages do
(``import serlfd_cli`` then ``gym.make("serlfd/RobotPush-v0")``): ``serlfd/RobotPushSimple-v0``,
``serlfd/RobotPush-v0``, ``serlfd/RobotRemoveAndPush-v0`` and ``serlfd/Pacman-v0``. The one
registration loop is in ``serlfd_cli.envs``; it imports gymnasium and numpy only (pybullet and
torch are loaded when an env or an agent is made).
"""

__version__ = "0.1.0"

# First of all, before numpy, torch or numba load: the kernels a run's numbers come from.
from serlfd_cli.system import numerics as _numerics  # noqa: E402

_numerics.apply()

from serlfd_cli import envs as _envs  # noqa: E402, F401  (registers the envs)
