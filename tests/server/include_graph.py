#!/usr/bin/python3
"""The server's units (a .h and its .cc) do not depend on each other in both directions,
directly or through a third: the include graph among server/ is acyclic.
Usage: include_graph.py SOURCE_DIR"""
import glob, os, re, sys

root = sys.argv[1]
units = {}
for f in glob.glob(os.path.join(root, "server", "**", "*.h"), recursive=True) + \
        glob.glob(os.path.join(root, "server", "**", "*.cc"), recursive=True):
    unit = os.path.splitext(os.path.relpath(f, root))[0]
    text = open(f, encoding="utf-8").read()
    deps = {os.path.splitext(i)[0] for i in re.findall(r'#include "(server/[^"]+)"', text)}
    units.setdefault(unit, set()).update(d for d in deps if d != unit)


def reach(u):
    seen, todo = set(), [u]
    while todo:
        for v in units.get(todo.pop(), ()):
            if v not in seen:
                seen.add(v)
                todo.append(v)
    return seen


closure = {u: reach(u) for u in units}
cycles = sorted({tuple(sorted((a, b))) for a in units for b in closure[a] if a != b and a in closure.get(b, ())})
for a, b in cycles:
    print("cycle: %s <-> %s" % (a, b))
print("%d server units, %d cycles" % (len(units), len(cycles)))
sys.exit(1 if cycles else 0)
