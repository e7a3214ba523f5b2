"""Breadcrumbs: what naming a crashing FMU costs per step (orchestrator/fmi_master/crash.py), paired in one process.

    python benchmarks/breadcrumbs.py [--flavour python|native] [--blocks N] [--rounds R]

One execution of the paper (16 FMU instances), its points run in blocks of 100, alternately (A B B A ...) by a loop
without the breadcrumb and by the master's own:

* the compiled loop: the library as built (its op and point stored before each op and point) against the same
  ``loop.c`` without the lines that store them, compiled with the same flags, both over the one ``Loop``;
* the interpreted loop: the master's bound calls (the call's code stored before each FMI call and cleared after it,
  the point once per point) against the same closures without those stores, over the one bus.

Per block the process's CPU time; per side the median over the blocks, each round; the rounds' B/A.
"""
import argparse
import ctypes
import statistics
import subprocess
import tempfile
import time
from ctypes import c_uint
from pathlib import Path

import fmpy
import numpy as np

from orchestrator.fleet import phase_structure
from orchestrator.fmi_master import compiled, crash
from orchestrator.fmi_master.compiled import CompiledLoop
from orchestrator.fmi_master.execution import Execution
from orchestrator.fmi_master.instances import FATAL, FmuCallError, Instance2
from orchestrator.fmi_master.master import FeedthroughFirst
from orchestrator.fmu_cache import load_models
from orchestrator.scenario import builtin, with_overrides

POINTS = 100  # a block


def _alternate(blocks, run_a, run_b):
    """Per-point CPU time of 2 * blocks blocks, A B B A ..., after two untimed ones: the medians of A and B."""
    times = {"A": [], "B": []}
    for b in range(2 * blocks + 2):
        side = "A" if (b // 2) % 2 == (b % 2) else "B"
        t0 = time.process_time_ns()
        (run_a if side == "A" else run_b)()
        if b >= 2:
            times[side].append((time.process_time_ns() - t0) / POINTS)
    return statistics.median(times["A"]), statistics.median(times["B"])


def _without_stores(tmp: Path):
    """The compiled loop's library from loop.c without its breadcrumb stores (same flags, same layout)."""
    source = compiled.SOURCE.read_text()
    kept = [line for line in source.splitlines() if "L->crumb->" not in line]
    assert len(kept) < len(source.splitlines()), "loop.c stores no breadcrumb"
    (tmp / "loop.c").write_text("\n".join(kept) + "\n")
    (tmp / "crash.h").write_text(compiled.HEADERS[0].read_text())
    headers = Path(fmpy.__file__).resolve().parent / "c-code"
    out = tmp / "cdl_loop_without.so"
    r = subprocess.run([compiled._compiler(), *compiled.CFLAGS, f"-I{headers}", f"-I{tmp}", "-o", str(out),
                        str(tmp / "loop.c"), *map(str, compiled.SOURCES[1:]), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lib = ctypes.PyDLL(str(out))
    lib.cdl_loop_block.restype = ctypes.c_int64
    lib.cdl_loop_block.argtypes = compiled.library().cdl_loop_block.argtypes
    lib.cdl_loop_abi.restype = ctypes.c_int64
    assert lib.cdl_loop_abi() == compiled.library().cdl_loop_abi()
    return lib


def compiled_pair(rs, models, blocks, without):
    h = rs.fleet.step
    structure = phase_structure(rs, POINTS * (2 * blocks + 3) * h, learning=True, references=rs.reference)
    with Execution(structure, models) as ex:
        loop = CompiledLoop(ex.algorithm("feedthrough"), [])
        mask, rows = np.zeros(POINTS, dtype=np.uint8), np.empty((POINTS, 1))
        k = [0]

        def block(lib):
            def run():
                done = lib.cdl_loop_block(ctypes.byref(loop.L), k[0], k[0] + POINTS, h, mask.ctypes.data,
                                          rows.ctypes.data)
                loop._crash.between()
                assert done == POINTS, loop.L.fail_kind
                k[0] += POINTS
            return run

        loop._crash.running(h)
        try:
            return _alternate(blocks, block(without), block(compiled.library()))
        finally:
            loop._crash.stopped()


def _bulk(self, fname, names, buf):
    """Instance2._bulk without the breadcrumb."""
    vrs, ptr = self._bulk_args(names, buf)
    n = len(names)
    vr = (c_uint * max(1, n))(*vrs)
    func, comp, name, log, failed = self.lib[fname], self.component, self.name, self.log, self.failed

    def call():
        try:
            status = func(comp, vr, n, ptr)
        except SystemError:
            status = FATAL
        if status > 1:
            failed[0] = status >= 3
            raise FmuCallError(name, fname, int(status), log)

    call.keep = (vr, buf)
    return call


def _stepper(self):
    """Instance2.stepper without the breadcrumb."""
    func, comp, name, log, failed = self.lib["fmi2DoStep"], self.component, self.name, self.log, self.failed

    def step(t, h):
        try:
            status = func(comp, t, h, 1)
        except SystemError:
            status = FATAL
        if status > 1:
            failed[0] = status >= 3
            raise FmuCallError(name, "fmi2DoStep", int(status), log)

    return step


def interpreted_pair(rs, models, blocks):
    h = rs.fleet.step
    structure = phase_structure(rs, POINTS * (2 * blocks + 3) * h, learning=True, references=rs.reference)
    with Execution(structure, models) as ex:
        w = ex.wiring
        own = Instance2._bulk, Instance2.stepper
        Instance2._bulk, Instance2.stepper = _bulk, _stepper
        try:
            plain = FeedthroughFirst(w)
            plain._calls()
        finally:
            Instance2._bulk, Instance2.stepper = own
        w._callables.clear()
        ours = FeedthroughFirst(w)
        ours._calls()
        point, state = crash.CALL, {"k": 0, "started": False}
        crash.run_step(h)

        def block(algo, store):
            def run():
                algo.started, k = state["started"], state["k"]
                for _ in range(POINTS):
                    if store:  # as run_loop: the point, once per point
                        point[1] = k
                    algo.communicate()
                    algo.step(k * h, h)
                    k += 1
                state["started"], state["k"] = algo.started, k
            return run

        return _alternate(blocks, block(plain, False), block(ours, True))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--flavour", choices=("python", "native"), default="native")
    ap.add_argument("--blocks", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    rs = with_overrides(builtin("paper"), flavour=a.flavour, t_learn=200.0)
    models = load_models(rs, quiet=True)
    with tempfile.TemporaryDirectory() as tmp:
        without = _without_stores(Path(tmp))
        for name, pair in (("compiled", lambda: compiled_pair(rs, models, a.blocks, without)),
                           ("interpreted", lambda: interpreted_pair(rs, models, a.blocks))):
            ratios = []
            for r in range(a.rounds):
                plain, ours = pair()
                ratios.append(ours / plain)
                print(f"{a.flavour} FMUs, {name} loop, round {r + 1}: {plain / 1e3:.2f} us per step without the "
                      f"breadcrumb, {ours / 1e3:.2f} us with it: {ours - plain:+.0f} ns, B/A {ours / plain:.4f}",
                      flush=True)
            print(f"{a.flavour} FMUs, {name} loop: B/A {statistics.median(ratios):.4f} (median of {a.rounds} rounds of "
                  f"{a.blocks} blocks of {POINTS} points each side)")


if __name__ == "__main__":
    main()
