"""The dependency rule's check (.ci/check_includes.py): it passes on this
tree, and fails on planted bad includes, naming each."""

import os
import subprocess
import sys
import tempfile
import unittest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
CHECK = os.path.join(ROOT, ".ci", "check_includes.py")


def run(root):
    return subprocess.run([sys.executable, CHECK, "--root", root], capture_output=True,
                          text=True, check=False)


def plant(root, files):
    for path, text in files.items():
        full = os.path.join(root, path)
        os.makedirs(os.path.dirname(full), exist_ok=True)
        with open(full, "w") as f:
            f.write(text)


class IncludeCheckTest(unittest.TestCase):
    def test_this_tree_keeps_the_rule_and_the_rule_is_printed(self):
        r = run(ROOT)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        self.assertIn("core/            itself, base\n", r.stdout)
        self.assertIn("every include keeps the dependency rule", r.stdout)

    def test_planted_bad_includes_fail_each_named(self):
        bad = {
            "core/a.cc": '#include "core/a.h"\n#include "server/store/sqlite.h"\n',
            "core/b.h": "#include <grpcpp/grpcpp.h>\n",
            "core/c.cc": '#include "ccbeta/v1/ccbeta.pb.h"\n',
            "client/d.cc": '#include "server/ccbeta_server.h"\n',
            "sim/paper/e.cc": '#include "server/service/proto_convert.h"\n',
            "robot/bridge/f.cc": '#include "sim/hexapod/hexapod.h"\n',
            "bench/g.cc": '#include "tests/support/daemon_process.h"\n',
            "server/store/h.cc": "#include <sqlite3.h>\n",
            "server/web/i.cc": '#include "server/service/estimators_service.h"\n',
            "robot/j.cc": '  #  include "gtest/gtest.h"\n',
        }
        good = {
            "core/ok.cc": '#include "core/ok.h"\n#include "base/status_macros.h"\n#include <vector>\n',
            "server/store/sqlite.cc": "#include <sqlite3.h>\n",
            "server/web/ok.cc": '#include "server/access/access.h"\n',
            "tests/x/ok.cc": '#include "server/store/sqlite.h"\n#include "gtest/gtest.h"\n',
            "build/core/generated.cc": '#include "server/ccbeta_server.h"\n',  # a build tree
        }
        with tempfile.TemporaryDirectory() as root:
            plant(root, {**bad, **good})
            r = run(root)
        self.assertEqual(r.returncode, 1, r.stdout + r.stderr)
        lines = [l for l in r.stdout.splitlines() if ": " in l and (".cc:" in l or ".h:" in l)]
        named = {l.split(":")[0] for l in lines}
        self.assertEqual(named, set(bad), r.stdout)
        self.assertIn('core/a.cc:2: "server/store/sqlite.h": core may not include server/store',
                      r.stdout)
        self.assertIn("core/b.h:1: <grpcpp/grpcpp.h>: core may not use gRPC", r.stdout)
        self.assertIn("server/store/h.cc:1: <sqlite3.h>: server/store may not use SQLite",
                      r.stdout)
        self.assertIn('bench/g.cc:1: "tests/support/daemon_process.h": bench may not include '
                      "tests", r.stdout)
        self.assertIn("10 include(s) break the dependency rule", r.stderr)


if __name__ == "__main__":
    unittest.main()
