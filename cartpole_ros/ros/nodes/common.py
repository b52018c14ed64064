"""What a node module imports, in one line: the framework the three nodes share.

The framework itself is split by concern (issue 12):

nodes/params.py    the parameter declarations (descriptors, shipped defaults, checks)
nodes/base.py      NodeMixin: parameter sets at run time, loop QoS, logging, /diagnostics
nodes/spin.py      the executor and the spin loop
nodes/lifetime.py  when a node process stops (signals, launcher gone, deadline, teardown)
nodes/usage.py     --help
nodes/main.py      run(): the main() of a node process

Import from those modules in new code; these names stay here for the node modules
(``from cartpole_ros.ros.nodes.common import NodeMixin, Param, Stat, rig_from_values, rig_params, run``).
"""

from cartpole_ros.ros.nodes.base import NodeMixin, RepeatedWarnings
from cartpole_ros.ros.nodes.main import precheck_args, run
from cartpole_ros.ros.nodes.params import Param, rig_from_values, rig_params
from cartpole_ros.ros.nodes.spin import make_executor
from cartpole_ros.ros.nodes.usage import parameter_specs
from cartpole_ros.core.statistics import Stat

__all__ = ["NodeMixin", "Param", "RepeatedWarnings", "Stat", "make_executor", "parameter_specs",
           "precheck_args", "rig_from_values", "rig_params", "run"]
