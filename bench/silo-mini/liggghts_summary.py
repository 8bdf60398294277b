#!/usr/bin/env python3
"""The figures of a LIGGGHTS run of silo-mini (standard library only).

    liggghts_summary.py RUNDIR [TAG]

Reads RUNDIR/log.liggghts (thermo lines every 1000 steps, the `Loop time` of each run) and
RUNDIR/TAG_settle.dump (TAG defaults to `lig`), writes RUNDIR/discharge.csv (t_s, n_in_sim,
n_out, m_out_kg) and prints `name = value` lines as the silo_mini example prints silo-dem's.
The definitions are SPEC.md's: Q the least-squares slope of the discharged mass over
[0.1, 0.5] s, rho_b = N m_p / (pi R_s^2 2 <z>), Beverloo with C = 0.58 and k = 1.4, and
particle-steps/s = (time-averaged grains in the simulation) x steps / discharge wall time.
"""
import math
import os
import re
import sys

R_S, D_O, D, RHO, G, N0, DT = 0.015, 0.015, 0.002, 2000.0, 9.81, 6000, 1e-5
M_P = math.pi / 6 * D ** 3 * RHO
FIT = (0.1, 0.5)
THERMO = re.compile(r"^\s*(\d+)\s+(\S+)\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s*$")
LOOP = re.compile(r"Loop time of (\S+) on (\d+) procs for (\d+) steps")


def slope(xs, ys):
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)


def discharge(log_path):
    """(t [s], grains in the simulation) of the discharge, and its (wall s, procs, steps)."""
    start, rows, loops = None, {}, []
    with open(log_path) as log:
        for line in log:
            if line.startswith("DISCHARGE_START"):
                start = int(line.split("=")[1])
                continue
            m = LOOP.search(line)
            if m:
                loops.append((float(m.group(1)), int(m.group(2)), int(m.group(3))))
                continue
            m = THERMO.match(line)
            if m and start is not None:
                step = int(m.group(1))
                rows[step] = int(m.group(3))
    if start is None or len(loops) < 2:
        sys.exit(f"{log_path}: no complete discharge (DISCHARGE_START and two runs) found")
    return [((s - start) * DT, rows[s]) for s in sorted(rows)], loops[-1]


def settled_heights(dump_path):
    """z [m] of every grain in the dump's last snapshot."""
    with open(dump_path) as f:
        lines = f.read().splitlines()
    last = max(i for i, line in enumerate(lines) if line.startswith("ITEM: TIMESTEP"))
    block = lines[last:]
    head = next(i for i, line in enumerate(block) if line.startswith("ITEM: ATOMS"))
    iz = block[head].split()[2:].index("z")
    return [float(line.split()[iz]) for line in block[head + 1:] if line.strip()]


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    rundir = sys.argv[1]
    tag = sys.argv[2] if len(sys.argv) > 2 else "lig"
    series, (wall, procs, steps) = discharge(os.path.join(rundir, "log.liggghts"))
    with open(os.path.join(rundir, "discharge.csv"), "w") as f:
        f.write("t_s,n_in_sim,n_out,m_out_kg\n")
        for t, n in series:
            f.write("%.4f,%d,%d,%.6e\n" % (t, n, N0 - n, (N0 - n) * M_P))
    window = [(t, (N0 - n) * M_P) for t, n in series if FIT[0] - 1e-9 <= t <= FIT[1] + 1e-9]
    q = slope([t for t, _ in window], [m for _, m in window])
    z = settled_heights(os.path.join(rundir, tag + "_settle.dump"))
    rho_b = N0 * M_P / (math.pi * R_S ** 2 * 2 * sum(z) / len(z))
    q_b = 0.58 * rho_b * math.sqrt(G) * (D_O - 1.4 * D) ** 2.5
    mean_grains = sum(
        0.5 * (a[1] + b[1]) * (b[0] - a[0]) for a, b in zip(series, series[1:])
    ) / (series[-1][0] - series[0][0])
    print("Q_kg_s = %.6g" % q)
    print("Q_over_beverloo = %.4f" % (q / q_b))
    print("rho_b_kg_m3 = %.2f" % rho_b)
    print("particle_steps_per_s = %.4g" % (mean_grains * steps / wall))
    print("wall_s = %.2f" % wall)
    print("nprocs = %d" % procs)


if __name__ == "__main__":
    main()
