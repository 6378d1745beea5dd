#!/usr/bin/env python3
"""The reference agent of `alfred-prep navigate --agent`: the simulator-free
baseline a new localizer has to beat.

It uses only what a model may see: the instructions and the spatial tokens
of each observation (never a revealed goal). From the current instruction
(L_k, else L_k+1) it picks the object classes the words name; at each step
it turns towards the largest token of those classes when it is more than 45
degrees off and walks otherwise; with none in view it explores (walks,
turns at walls). Its goal estimate (`goal_pred`) is the direction of that
token. Deterministic: the same messages give the same replies.

Protocol (schemas/agent.schema.json): one JSON object per line on stdin
(`start`, `observe`, `end`); one reply per `observe` on stdout.

    alfred-prep navigate --agent "python3 schemas/reference_agent.py" --out ref.jsonl
"""

import json
import math
import os
import re
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

# Words of the instructions that name a class differently.
SYNONYMS = {
    "refrigerator": ["Fridge"],
    "counter": ["CounterTop"],
    "countertop": ["CounterTop"],
    "stove": ["StoveBurner", "StoveKnob"],
    "oven": ["StoveBurner"],
    "burner": ["StoveBurner"],
    "trash": ["GarbageCan"],
    "garbage": ["GarbageCan"],
    "bin": ["GarbageCan"],
    "couch": ["Sofa"],
    "tv": ["Television"],
    "lamp": ["FloorLamp", "DeskLamp"],
    "table": ["DiningTable", "CoffeeTable", "SideTable"],
    "nightstand": ["SideTable"],
    "sink": ["SinkBasin", "Sink"],
    "tub": ["BathtubBasin", "Bathtub"],
    "bathtub": ["BathtubBasin", "Bathtub"],
    "shelf": ["Shelf"],
    "dresser": ["Dresser"],
    "bed": ["Bed"],
    "desk": ["Desk"],
    "toilet": ["Toilet"],
}


def load_classes(path=None):
    path = path or os.path.join(HERE, "..", "src", "scene", "classes.json")
    with open(path) as f:
        v = json.load(f)
    names = v["classes"] if isinstance(v, dict) else v
    return {name: i + 1 for i, name in enumerate(names)}


def words_of(name):
    return [w.lower() for w in re.findall(r"[A-Z][a-z]*|[a-z]+", name)]


class Agent:
    def __init__(self, classes):
        self.ids = classes
        self.keywords = {}
        for name in classes:
            ws = words_of(name)
            self.keywords.setdefault("".join(ws), set()).add(name)
            self.keywords.setdefault(" ".join(ws), set()).add(name)
        for word, names in SYNONYMS.items():
            for n in names:
                if n in classes:
                    self.keywords.setdefault(word, set()).add(n)
        self.targets = set()
        self.t = 0

    def classes_named(self, text):
        text = " " + re.sub(r"[^a-z ]", " ", (text or "").lower()) + " "
        found = set()
        for kw, names in self.keywords.items():
            if f" {kw} " in text or f" {kw}s " in text:
                found |= names
        return {self.ids[n] for n in found}

    def start(self, msg):
        self.targets = self.classes_named(msg.get("instruction")) or self.classes_named(
            msg.get("next_instruction")
        )
        self.turns = 0
        self.side = "RotateRight_90" if len(msg.get("task_id", "")) % 2 else "RotateLeft_90"

    def observe(self, msg):
        t = msg["t"]
        if t >= 300:
            return {"action": "<<stop>>"}
        best = None
        for vec, cid in zip(msg["token_vec"], msg["token_class_id"]):
            if cid in self.targets:
                area = vec[3] * vec[4]
                if best is None or area > best[0]:
                    best = (area, vec)
        blocked = msg["last_action"] == "MoveAhead_25" and msg["last_action_ok"] is False
        if best is not None:
            s, c = best[1][0], best[1][1]
            theta = math.degrees(math.atan2(s, c))
            if blocked:
                action = self.side
            elif abs(theta) > 45:
                action = "RotateRight_90" if theta > 0 else "RotateLeft_90"
            else:
                action = "MoveAhead_25"
            return {"action": action, "goal_pred": [s, c]}
        # Nothing named in view: explore, turning at walls and now and then.
        if blocked or (t > 0 and t % 12 == 0):
            return {"action": self.side}
        return {"action": "MoveAhead_25"}


def main():
    classes = load_classes(os.environ.get("ALFRED_PREP_CLASSES"))
    agent = Agent(classes)
    for line in sys.stdin:
        msg = json.loads(line)
        kind = msg.get("type")
        if kind == "start":
            agent.start(msg)
        elif kind == "observe":
            sys.stdout.write(json.dumps(agent.observe(msg)) + "\n")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
