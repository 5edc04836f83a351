#!/usr/bin/env python3
"""The dependency rule, executable: reads every #include of the C++ sources
and fails when a folder includes what its layer may not.

    .ci/check_includes.py [--root DIR] [--quiet]

Prints the rule it enforces, then each violation as FILE:LINE: what was
included and why it may not be; exits 1 if there is any, 0 otherwise.
docs/ARCHITECTURE.md explains the layers.
"""

import argparse
import os
import re
import sys

from cxx_sources import cxx_sources

# Our own folders, most specific first: the layer a file belongs to is the
# first whose path is a prefix of the file's.
LAYERS = [
    "base", "core", "proto",
    "server/store", "server/access", "server/service", "server/web", "server/cluster", "server",
    "client/cli", "client",
    "robot/bridge", "robot",
    "sim/learners", "sim/hexapod", "sim/fakebot", "sim/paper", "sim/plot", "sim/demo", "sim",
    "bench", "tests",
]

# What each layer may include of ours: layers, or single headers where only
# one file of a layer is meant. A layer always may include itself.
MAY_INCLUDE = {
    "base": [],
    "core": ["base"],
    "server/store": ["core", "base"],
    "server/access": ["core", "base"],
    "server/service": ["server/store", "server/access", "core", "base"],
    "server/web": ["server/access", "core", "base"],
    # Cluster mode: etcd's client (its generated stubs count as gRPC).
    "server/cluster": ["core", "base", "server/service/router.h", "server/service/replication.h",
                       "server/service/proto_convert.h"],
    "server": ["server/store", "server/access", "server/service", "server/web", "server/cluster",
               "core", "base"],
    "client": ["base"],
    # `ccbeta inspect` reads a database file through the store.
    "client/cli": ["client", "core", "base", "server/store",
                   "server/service/proto_convert.h"],
    "robot": ["base"],
    "robot/bridge": ["robot", "sim/learners", "client", "core", "base"],
    "sim/learners": ["client", "core", "base"],
    "sim/hexapod": ["robot", "sim/learners", "sim/plot", "client", "core", "base"],
    "sim/fakebot": ["robot", "sim/hexapod", "base"],
    "sim/paper": ["sim/plot", "core", "base"],
    "sim/plot": ["base"],
    "sim/demo": ["client", "base"],
    "sim": ["base"],
    "bench": ["client", "core", "base", "server/store/sqlite.h"],
    "tests": ["*"],
}

# Libraries that only some layers may include, by the include's form.
# (Abseil, the C and C++ libraries and the other packaged libraries are
# anyone's.)
LIBRARIES = {
    "gRPC": re.compile(r'^[<"](grpcpp/|grpc/|grpc\+\+/|ccbeta/v1/[^>"]*\.grpc\.pb\.h|'
                       r'grpc/health/v1/[^>"]*\.grpc\.pb\.h|etcd/[^>"]*\.grpc\.pb\.h)'),
    "protobuf": re.compile(r'^[<"](google/protobuf/|ccbeta/v1/|grpc/health/v1/|etcd/)'),
    "SQLite": re.compile(r'^[<"]sqlite3\.h[>"]'),
    "test frameworks": re.compile(r'^[<"](gtest/|gmock/)'),
}
MAY_USE = {
    "gRPC": ["server/service", "server/cluster", "server", "client", "client/cli", "robot/bridge",
             "sim/learners", "sim/hexapod", "sim/demo", "bench", "tests"],
    "protobuf": ["server/service", "server/cluster", "server", "client", "client/cli",
                 "robot/bridge", "sim/learners", "sim/hexapod", "sim/demo", "bench", "tests"],
    # The one SQLite wrapper.
    "SQLite": ["server/store/sqlite.cc", "tests"],
    "test frameworks": ["tests"],
}

INCLUDE = re.compile(r'^\s*#\s*include\s+([<"][^>"]+[>"])')


def layer_of(path):
    """The layer of a path relative to the root, or None if it is not ours."""
    for layer in LAYERS:
        if path == layer or path.startswith(layer + "/"):
            return layer
    return None


def allowed(rules, target):
    """Whether a rule list admits `target` (a path relative to the root)."""
    for rule in rules:
        if rule == "*" or target == rule or target.startswith(rule + "/"):
            return True
    return False


def check(root):
    violations = []
    for path in cxx_sources(root):
        layer = layer_of(path)
        if layer is None or layer == "proto":
            continue
        with open(os.path.join(root, path), "rb") as f:
            lines = f.read().decode("utf-8", "replace").split("\n")
        for number, line in enumerate(lines, 1):
            m = INCLUDE.match(line)
            if not m:
                continue
            spelled = m.group(1)
            name = spelled[1:-1]
            for library, pattern in LIBRARIES.items():
                if pattern.match(spelled) and not allowed(MAY_USE[library], path) and \
                        not allowed(MAY_USE[library], layer):
                    violations.append(f"{path}:{number}: {spelled}: {layer} may not use "
                                      f"{library}")
            target_layer = layer_of(name)
            if spelled.startswith('"') and target_layer not in (None, "proto", layer):
                if not allowed(MAY_INCLUDE[layer], name):
                    violations.append(f"{path}:{number}: {spelled}: {layer} may not include "
                                      f"{target_layer}")
    return violations


def print_rule():
    print("The dependency rule (.ci/check_includes.py): a folder may include")
    for layer in LAYERS:
        if layer == "proto":
            continue
        ours = MAY_INCLUDE[layer]
        uses = [lib for lib, who in MAY_USE.items() if layer in who]
        print(f"  {layer + '/':16} itself, " + (", ".join(ours) if ours else "nothing else of ours")
              + ("; " + ", ".join(uses) if uses else ""))
    print("  (SQLite only in server/store/sqlite.cc; generated API headers count as protobuf and "
          "gRPC; Abseil and the other libraries are anyone's)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", default=os.path.join(os.path.dirname(__file__), ".."))
    parser.add_argument("--quiet", action="store_true", help="do not print the rule")
    args = parser.parse_args()
    if not args.quiet:
        print_rule()
    violations = check(args.root)
    for v in violations:
        print(v)
    if violations:
        print(f"{len(violations)} include(s) break the dependency rule", file=sys.stderr)
        return 1
    print("every include keeps the dependency rule")
    return 0


if __name__ == "__main__":
    sys.exit(main())
