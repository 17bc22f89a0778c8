"""A task term of one's own (docs/controllers.md "Adding a task"): keep the robots spread out.

Named in TOML as "my_tasks:spread" with this folder on PYTHONPATH (and on every cluster
worker's), for instance beside the field:

    [sim.task]
    field = 1.0
    "my_tasks:spread" = 0.5
"""

import numpy as np
import taichi as ti


@ti.func
def spread(r):
    """How far robot i's nearest perceived neighbour is, as a fraction of the sensor range
    (1 when it perceives none). Inputs 0-3 are 2 d_q / sensor_range - 1 per quadrant."""
    near = 1.0
    for q in ti.static(range(4)):
        near = ti.min(near, 0.5 * (r.inputs[q] + 1.0))
    return near


def spread_numpy(view):
    """The same in NumPy over a batch (optional: the reference simulator and tests use it)."""
    return np.minimum(1.0, 0.5 * (view.inputs[..., :4] + 1.0).min(axis=-1))


spread.reference = spread_numpy
