"""Determinism (docs/model.md §2 and §6): the same seeds give bit-identical fitness in one
process, whatever the batch (tests/test_golden.py checks every case in another process on one
thread). Spawns and reservoirs are drawn on the host from NumPy streams, each thread writes only
its own swarm and collision sums are gathered in a fixed order, so nothing depends on
scheduling.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import marked_outputs

import taichi_swarm as ts
from taichi_swarm.sim import seeds as seedlib

STEPS = 300
MARK = "FITNESS:"

# 8 candidates x 2 repetitions, 300 periods: enough collisions and neighbours for any
# order-dependence to show in the last bits.
SETUP = """
import numpy as np
import taichi_swarm as ts
from taichi_swarm.sim import seeds as seedlib

def problem():
    cfg = ts.SimConfig(arena_size=10.0)
    rng = np.random.default_rng(123)
    genomes = rng.uniform(-2.0, 2.0, (8, 18))
    reservoirs = rng.uniform(-1.0, 1.0, (8, 9, 9))
    sd = seedlib.spawn_seeds(7, 0, [0], 0, 8, 2)[0]
    return cfg, genomes, reservoirs, sd
"""

SCRIPT = (
    SETUP
    + f"""
import sys
ts.init("cpu", cpu_threads=int(sys.argv[1]), fast_math=False)
cfg, genomes, reservoirs, sd = problem()
fitness = ts.evaluate(cfg, genomes, reservoirs, sd, reduce=None, steps={STEPS})
assert fitness.shape == (8, 2) and fitness.dtype == np.float64
print("{MARK}" + fitness.tobytes().hex(), flush=True)
"""
)


def _problem():
    namespace: dict = {}
    exec(SETUP, namespace)  # the same problem as the subprocesses, from the same text
    return namespace["problem"]()


def _run_processes(threads: list[int]) -> list[str]:
    """One process per thread count (concurrently): their fitness hex strings."""
    return marked_outputs(SCRIPT, threads, MARK)


@pytest.mark.gpu
def test_a_gpu_backend_agrees_closely_with_the_cpu():
    """Bits across processes and thread counts are tests/test_golden.py's (every case on one
    thread in a fresh process against all cores here); a GPU backend rounds differently and
    must still agree closely with a CPU process over 300 periods."""
    [one] = _run_processes([1])
    fitness = np.frombuffer(bytes.fromhex(one), dtype=np.float64).reshape(8, 2)
    assert np.all((fitness > 0) & (fitness < 1)) and np.ptp(fitness) > 0.01  # a real result
    cfg, genomes, reservoirs, sd = _problem()
    here = ts.evaluate(cfg, genomes, reservoirs, sd, reduce=None, steps=STEPS)
    np.testing.assert_allclose(here, fitness, rtol=0, atol=1e-3)


def test_repeatable_in_process():
    cfg, genomes, reservoirs, sd = _problem()
    a = ts.evaluate(cfg, genomes, reservoirs, sd, reduce=None, steps=STEPS)
    b = ts.evaluate(cfg, genomes, reservoirs, sd, reduce=None, steps=STEPS)
    np.testing.assert_array_equal(a, b)
    # a fresh Simulator for the same swarms gives the same bits as the cached one
    sim = ts.Simulator(cfg, 16)
    sim.reset(sd.reshape(-1))
    sim.set_controllers(np.repeat(genomes, 2, axis=0), np.repeat(reservoirs, 2, axis=0))
    c = sim.run(steps=STEPS).fitness.reshape(8, 2)
    np.testing.assert_array_equal(a, c)
    # and a swarm's result does not depend on the other swarms of the batch
    single = ts.evaluate(cfg, genomes[3:4], reservoirs[3:4], sd[3:4], reduce=None, steps=STEPS)
    np.testing.assert_array_equal(single[0], a[3])
    assert seedlib.spawn_seed(7, 0, 0, 0, 3, 1) == int(sd[3, 1])
