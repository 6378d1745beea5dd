#!/usr/bin/env python3
"""A scripted agent for tests/navigate.rs: `MODE [LOG]`.

  actions:A,B,...   replies with these actions in order at every unit
                    (`<<stop>>` after them), with goal_pred [0, 1]
  exit:N            walks ahead, and exits (status 3) at observation N,
                    saying why on stderr
  hang:N            never answers observation N
  garbage:N         answers observation N with a line that is not JSON

Every message received is appended to LOG (one JSON object a line).
"""
import json
import sys
import time

mode, arg = sys.argv[1].split(":", 1)
log = open(sys.argv[2], "a") if len(sys.argv) > 2 else None
seen = 0
for line in sys.stdin:
    msg = json.loads(line)
    if log:
        log.write(json.dumps(msg) + "\n")
        log.flush()
    if msg["type"] == "start":
        # The failure modes walk ahead until they fail.
        script = [a for a in arg.split(",") if a] if mode == "actions" else ["MoveAhead_25"] * 1000
        step = 0
        continue
    if msg["type"] != "observe":
        continue
    seen += 1
    if mode == "exit" and seen == int(arg):
        print("scripted agent: exiting on purpose", file=sys.stderr, flush=True)
        sys.exit(3)
    if mode == "hang" and seen == int(arg):
        print("scripted agent: hanging on purpose", file=sys.stderr, flush=True)
        time.sleep(3600)
    if mode == "garbage" and seen == int(arg):
        print("this is not json", flush=True)
        continue
    action = script[step] if step < len(script) else "<<stop>>"
    step += 1
    print(json.dumps({"action": action, "goal_pred": [0.0, 1.0]}), flush=True)
