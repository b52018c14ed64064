"""``--respawn``: restart a loop node that died, then bring the loop back (plain Python; the graph
work goes through the graph client).

What happens after ``controller_node`` (say) exits on its own:

1. one line says so, and that it is respawned in ``--respawn-delay`` s (n of ``--respawn-limit``);
2. at once, before anything is restarted, the launcher resets the other loop nodes in the order
   they depend on each other: ``plant/reset`` (back to the initial state, held until the next
   valid command, 0 V), ``observer/reset`` (estimate restarted), ``controller/reset`` (history
   cleared, a latched fault cleared; it re-arms on in-limit estimates).  The pendulum is held
   while the node comes back, and the new node only ever sees the held state (a fresh
   controller fed the falling pendulum's last estimates would latch a trip fault).  A service
   that does not answer is named in one line and the sequence goes on;
3. the node is started again with the same command line -- its warm standby told to go, at
   SCHED_FIFO 1 while it makes its node (processes.raise_to_fifo), else a new process;
4. once the graph shows a publisher of its output topic that was not there before (a new
   endpoint; the dead process's endpoints linger in discovery until their lease runs out) it
   is back; the plant is released by its first valid command: the loop has closed again.  The
   launcher says how long after the death that was (the figure docs/reliability.md quotes),
   once the loop has kept commanding for ``SETTLE_S``; a gap in the commands before that (the
   controller latched a fault on a new node's late first outputs) is reset again.

The respawned process is a new process: the kernel's parent-death signal and the node's parent
watch hold for it as for the first one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from cartpole_ros.ros import topics

RESET_ORDER = ("plant", "observer", "controller")
# The topic whose new publisher says a respawned node is up.
OUTPUT_TOPIC = {"plant": topics.JOINT_STATES, "observer": topics.STATE_ESTIMATE, "controller": topics.VOLTAGE_CMD}
UP_TIMEOUT_S = 30.0  # a respawned node not in the graph by then: the run fails
CLOSE_TIMEOUT_S = 30.0  # the loop not closed again by then after the resets: the run fails
# After the release the loop must keep commanding for SETTLE_S before it counts as closed again;
# a gap of SETTLE_GAP_S without a command in that window (the controller latched a fault: a new
# node's first outputs came late) means reset again, at most SETTLE_RESETS times.
SETTLE_S = 1.0
SETTLE_GAP_S = 0.6  # > the controller's ride_through_s (0.5 s): a gap it rides through is no break
SETTLE_RESETS = 3


@dataclass
class Respawn:
    """One respawn in progress."""

    role: str
    name: str
    died_wall: float  # time.time() when the launcher saw the death
    due: float  # time.monotonic() of the restart
    old_gids: set = field(default_factory=set)
    started: float | None = None  # monotonic, when the new process was started
    in_graph_wall: float | None = None  # time.time() when its new publisher was seen
    reset_wall: float | None = None  # time.time() when the reset sequence began
    reset_done_wall: float | None = None  # ... and ended
    released_wall: float | None = None  # stamp (s) the plant was released after the last reset
    commands_seen: int = -1  # the graph client's voltage_cmd count when last looked at ...
    command_wall: float = 0.0  # ... and when it last changed
    resets: int = 0  # resets after the first (the loop broke again while settling)
    phase: str = "waiting"  # waiting -> starting -> started (in the graph) -> up (reset done)

    def new_publisher(self, publishers: list[tuple[str, bytes]]) -> bool:
        return any(gid not in self.old_gids for _name, gid in publishers)
