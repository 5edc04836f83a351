#!/usr/bin/env python3
"""No product function longer than a screen: measures every function body of
the C++ product code and fails when one is longer than the limit.

    .ci/check_function_length.py [--root DIR] [--limit 80] [--top 10]

A function's length is the lines from its opening brace to its closing brace,
both counted; lambdas and local classes count toward the function they are
in. Tests (tests/), generated code (build trees) and third-party code are not
product code. Prints the longest functions, then each one over the limit as
FILE:LINE: NAME: N lines; exits 1 if there is any, 0 otherwise.
"""

import argparse
import os
import re
import sys

from cxx_sources import cxx_sources

# Top-level folders that hold no product code.
NOT_PRODUCT = ("tests",)

# Words that, before a brace, open a scope that is not a function body.
SCOPE = re.compile(r"\b(namespace|class|struct|union|enum)\b")
CONTROL = re.compile(r"\b(if|for|while|switch|catch|do|else|try)\b\s*$")


def strip(text):
    """The text with comments, string and character literals blanked (newlines
    kept, so line numbers stay right)."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            i = j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            j = n if j < 0 else j + 2
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif c == "R" and text.startswith('R"', i) and (i == 0 or not text[i - 1].isalnum()):
            m = re.match(r'R"([^(\s]*)\(', text[i:])
            if not m:
                out.append(c)
                i += 1
                continue
            end = ")" + m.group(1) + '"'
            j = text.find(end, i + m.end())
            j = n if j < 0 else j + len(end)
            out.append('""' + re.sub(r"[^\n]", "", text[i:j]))
            i = j
        elif c in "\"'":
            # A digit separator (1'000'000) is not a character literal.
            if c == "'" and i > 0 and text[i - 1].isalnum() and i + 1 < n and text[i + 1].isalnum():
                out.append(" ")
                i += 1
                continue
            j = i + 1
            while j < n and text[j] != c and text[j] != "\n":
                j += 2 if text[j] == "\\" else 1
            out.append(c + c)
            i = j + 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def functions(text):
    """Yields (name, first line, line count) of each outermost function body."""
    code = strip(text)
    # Preprocessor lines are not code.
    code = re.sub(r"(?m)^\s*#.*(\\\n.*)*$", lambda m: "\n" * m.group(0).count("\n"), code)
    stack = []  # for each open brace: (kind, name, line)
    line = 1
    head_start = 0
    for i, c in enumerate(code):
        if c == "\n":
            line += 1
        elif c == "{":
            head = code[head_start:i]
            if any(kind == "function" for kind, _, _ in stack):
                stack.append(("inner", "", line))
            else:
                stack.append(classify(head, line))
            if stack[-1][0] != "member-init":
                head_start = i + 1
        elif c == "}":
            if stack:
                kind, name, start = stack.pop()
                if kind == "function":
                    yield name, start, line - start + 1
                if kind == "member-init":
                    continue  # the constructor's head goes on
            head_start = i + 1
        elif c == ";":
            head_start = i + 1
    return


def classify(head, line):
    """What a brace opens, from the text since the previous brace or semicolon."""
    flat = " ".join(head.split())
    # An access specifier ends a class's previous member.
    flat = re.sub(r"^.*\b(public|private|protected)\s*:(?!:)", "", flat).strip()
    if SCOPE.search(flat) and "(" not in flat.split("=")[0]:
        return ("scope", "", line)
    if flat.startswith("extern"):
        return ("scope", "", line)
    # A brace initializer in a constructor's member list (`: a_{1}, b_{2} {`).
    if re.search(r"\)\s*(noexcept\s*)?:(?!:)", flat) and re.search(r"[\w>]$", flat):
        return ("member-init", "", line)
    if ")" not in flat or "=" in flat.split("(")[0] or CONTROL.search(flat):
        return ("other", "", line)
    # The function's name: the identifier before the first parenthesis of its
    # parameter list (skipping operator overloads' own parentheses).
    m = re.search(r"((?:[\w:~]+::)?(?:operator\s*\S+?|~?\w+))\s*\(", flat)
    name = m.group(1) if m else flat[:40]
    return ("function", name, line)


def measure(root):
    found = []
    for path in cxx_sources(root, skip=NOT_PRODUCT):
        with open(os.path.join(root, path), "rb") as f:
            text = f.read().decode("utf-8", "replace")
        for name, start, length in functions(text):
            found.append((length, path, start, name))
    found.sort(key=lambda f: (-f[0], f[1], f[2]))
    return found


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", default=os.path.join(os.path.dirname(__file__), ".."))
    parser.add_argument("--limit", type=int, default=80)
    parser.add_argument("--top", type=int, default=10, help="how many of the longest to list")
    args = parser.parse_args()
    found = measure(args.root)
    print(f"The {args.top} longest product functions (limit {args.limit} lines):")
    for length, path, start, name in found[:args.top]:
        print(f"  {length:4} {path}:{start} {name}")
    over = [f for f in found if f[0] > args.limit]
    for length, path, start, name in over:
        print(f"{path}:{start}: {name}: {length} lines, over {args.limit}")
    if over:
        print(f"{len(over)} function(s) longer than {args.limit} lines", file=sys.stderr)
        return 1
    print(f"every product function is within {args.limit} lines ({len(found)} measured)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
