#!/usr/bin/env python3
"""A straightforward Python (json + pyarrow) version of `alfred-prep labels`'
steps table: the side-by-side baseline for bench/labels.sh, and an
independent cross-check of the Rust output (--compare DIR).

Usage: labels_baseline.py DATA_ROOT OUT_DIR [--compare RUST_OUT]
"""
import glob
import json
import math
import os
import sys

import pyarrow as pa
import pyarrow.parquet as pq

MOVES = {0: (0, 1), 90: (1, 0), 180: (0, -1), 270: (-1, 0)}


def wrap(a):
    a = math.fmod(a, 360.0)
    if a > 180:
        a -= 360
    elif a <= -180:
        a += 360
    return a


def episode_rows(split, d, cols):
    ia = d["scene"]["init_action"]
    gx, gz = round(ia["x"] / 0.25), round(ia["z"] / 0.25)
    r, h = int(ia["rotation"]), int(ia["horizon"])
    hp = d["plan"]["high_pddl"]
    if hp and hp[-1]["planner_action"]["action"] == "End":
        hp = hp[:-1]
    low = d["plan"]["low_actions"]
    poses, goal = [], {}
    for a in low:
        poses.append((gx, gz, r, h))
        act = a["discrete_action"]["action"]
        if act == "MoveAhead_25":
            dx, dz = MOVES[r]
            gx, gz = gx + dx, gz + dz
        elif act == "RotateLeft_90":
            r = (r - 90) % 360
        elif act == "RotateRight_90":
            r = (r + 90) % 360
        elif act == "LookDown_15" and h + 15 <= 60:
            h += 15
        elif act == "LookUp_15" and h - 15 >= -30:
            h -= 15
        goal[a["high_idx"]] = (gx, gz, r, h)
    for t, (a, (px, pz, pr, ph)) in enumerate(zip(low, poses)):
        k = a["high_idx"]
        sub = hp[k]["planner_action"]["action"]
        nav = sub == "GotoLocation"
        cols["split"].append(split)
        cols["task_id"].append(d["task_id"])
        cols["t"].append(t)
        cols["high_idx"].append(k)
        cols["subgoal_type"].append(sub)
        cols["action"].append(a["discrete_action"]["action"])
        cols["x"].append(px * 0.25)
        cols["z"].append(pz * 0.25)
        cols["rotation"].append(pr)
        cols["horizon"].append(ph)
        cols["is_nav"].append(nav)
        if nav:
            g = goal[k]
            dx, dz = (g[0] - px) * 0.25, (g[1] - pz) * 0.25
            dist = math.hypot(dx, dz)
            bearing = math.degrees(math.atan2(dx, dz)) if dist > 1e-6 else g[2]
            rel = math.radians(wrap(bearing - pr))
            cols["goal_sin"].append(math.sin(rel))
            cols["goal_cos"].append(math.cos(rel))
            cols["goal_dist"].append(dist)
        else:
            cols["goal_sin"].append(0.0)
            cols["goal_cos"].append(0.0)
            cols["goal_dist"].append(None)


def main():
    root, out = sys.argv[1], sys.argv[2]
    names = ["split", "task_id", "t", "high_idx", "subgoal_type", "action", "x", "z",
             "rotation", "horizon", "is_nav", "goal_sin", "goal_cos", "goal_dist"]
    cols = {n: [] for n in names}
    files = sorted(glob.glob(os.path.join(root, "*", "*", "traj_data.json"))
                   + glob.glob(os.path.join(root, "*", "*", "*", "traj_data.json")))
    for f in files:
        split = os.path.relpath(f, root).split(os.sep)[0]
        with open(f) as fh:
            d = json.load(fh)
        if "plan" not in d:
            continue
        episode_rows(split, d, cols)
    os.makedirs(out, exist_ok=True)
    table = pa.table(cols)
    pq.write_table(table, os.path.join(out, "steps.parquet"), compression="zstd")
    print(f"baseline: {len(files)} files, {table.num_rows} steps")
    if "--compare" in sys.argv:
        rust = pq.read_table(os.path.join(sys.argv[sys.argv.index("--compare") + 1], "steps"))
        assert rust.num_rows == table.num_rows, (rust.num_rows, table.num_rows)
        for n in names:
            a, b = rust.column(n).to_pylist(), table.column(n).to_pylist()
            if n in ("goal_sin", "goal_cos", "goal_dist"):
                bad = sum(1 for x, y in zip(a, b) if (x is None) != (y is None)
                          or (x is not None and abs(x - y) > 1e-9))
            else:
                bad = sum(1 for x, y in zip(a, b) if x != y)
            assert bad == 0, f"column {n}: {bad} rows differ"
        print(f"compare: all {len(names)} columns of {table.num_rows} rows agree")


if __name__ == "__main__":
    main()
