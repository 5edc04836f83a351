"""The function-length check (.ci/check_function_length.py): it passes on
this tree, measures bodies as a reader counts them (lambdas, braces in
strings and comments, member initializers), and fails on a planted long
function, naming it."""

import os
import subprocess
import sys
import tempfile
import unittest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
CHECK = os.path.join(ROOT, ".ci", "check_function_length.py")
sys.path.insert(0, os.path.dirname(CHECK))
import check_function_length  # noqa: E402


def run(root, *extra):
    return subprocess.run([sys.executable, CHECK, "--root", root, *extra], capture_output=True,
                          text=True, check=False)


def body(lines):
    return "".join(f"  x += {i};\n" for i in range(lines))


class FunctionLengthCheckTest(unittest.TestCase):
    def test_this_tree_passes_and_lists_the_longest(self):
        r = run(ROOT)
        self.assertEqual(r.returncode, 0, r.stdout + r.stderr)
        self.assertIn("The 10 longest product functions (limit 80 lines):", r.stdout)
        self.assertIn("every product function is within 80 lines", r.stdout)

    def test_lengths_are_counted_as_a_reader_counts_them(self):
        text = (
            "namespace a {\n"                                    # 1
            "class Foo {\n"                                      # 2
            " public:\n"                                         # 3
            "  Foo(int x) : a_(x), b_{x, 2}, c_{} {\n"           # 4
            "    int y = 1;\n"                                   # 5
            "  }\n"                                              # 6
            "  int f() const { return 1; }\n"                    # 7
            "};\n"                                               # 8
            "auto g() -> std::vector<int> {\n"                   # 9
            "  auto l = [](int) {\n"                             # 10
            "    return 2;\n"                                    # 11
            "  };\n"                                             # 12
            "  const char* s = \"{ not a brace\"; // {\n"        # 13
            "  char c = '{';  /* { */\n"                         # 14
            "  if (s) { return {}; }\n"                          # 15
            "  return {};\n"                                     # 16
            "}\n"                                                # 17
            "}  // namespace a\n")
        found = list(check_function_length.functions(text))
        self.assertEqual(found, [("Foo", 4, 3), ("f", 7, 1), ("g", 9, 9)])

    def test_a_planted_long_function_fails_named(self):
        files = {
            "core/long.cc": "namespace x {\nint Long() {\n  int x = 0;\n" + body(80) +
                            "  return x;\n}\n}  // namespace x\n",
            "core/fine.cc": "int Fine() {\n" + body(78) + "}\n",
            "tests/core/long_test.cc": "void T() {\n" + body(200) + "}\n",  # tests aside
        }
        with tempfile.TemporaryDirectory() as root:
            for path, text in files.items():
                full = os.path.join(root, path)
                os.makedirs(os.path.dirname(full), exist_ok=True)
                with open(full, "w") as f:
                    f.write(text)
            r = run(root)
        self.assertEqual(r.returncode, 1, r.stdout + r.stderr)
        self.assertIn("core/long.cc:2: Long: 84 lines, over 80", r.stdout)
        self.assertIn("1 function(s) longer than 80 lines", r.stderr)
        self.assertNotIn("long_test", r.stdout)
        self.assertIn("    80 core/fine.cc:1 Fine", r.stdout)


if __name__ == "__main__":
    unittest.main()
