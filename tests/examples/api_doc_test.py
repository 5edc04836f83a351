"""Every example of docs/API.md, as a reader would copy it.

Fenced blocks tagged `python` run with Debian's python3 and the built
client, `js` blocks run as ES modules with the Node client, each against a
fresh ccbetad (the address 127.0.0.1:50051 in the text is replaced by the
test server's). A `cpp` block must be an excerpt, verbatim, of a C++
program that the build compiles and ctest runs. A block whose tag says
`fragment` is not run; `sh`, `cmake` and the like are not code to run.

Usage: api_doc_test.py API_MD CCBETAD PYTHONPATH NODE_PACKAGE CPP_SOURCES...
"""

import os
import re
import subprocess
import sys
import tempfile
import time

DOC, CCBETAD, PYTHONPATH, NODE_PACKAGE = map(os.path.abspath, sys.argv[1:5])
CPP_SOURCES = sys.argv[5:]
FENCE = re.compile(r"^```([^\n]*)\n(.*?)^```$", re.S | re.M)


def blocks():
    text = open(DOC, encoding="utf-8").read()
    for m in FENCE.finditer(text):
        info = m.group(1).split()
        line = text.count("\n", 0, m.start()) + 1
        yield (info[0] if info else ""), "fragment" in info, m.group(2), line


def with_server(run):
    with tempfile.TemporaryDirectory() as work:
        target = "unix:" + os.path.join(work, "sock")
        server = subprocess.Popen([CCBETAD, "--listen=" + target,
                                   "--db=" + os.path.join(work, "db")], stderr=subprocess.PIPE)
        try:
            for _ in range(300):
                if os.path.exists(os.path.join(work, "sock")):
                    break
                time.sleep(0.02)
            return run(work, target)
        finally:
            server.terminate()
            server.wait(30)


def run_python(code):
    def run(work, target):
        return subprocess.run([sys.executable, "-c", code.replace("127.0.0.1:50051", target)],
                              env=dict(os.environ, PYTHONPATH=PYTHONPATH), capture_output=True,
                              text=True, timeout=120, cwd=work)
    return with_server(run)


def run_js(code):
    def run(work, target):
        os.makedirs(os.path.join(work, "node_modules"))
        os.symlink(NODE_PACKAGE, os.path.join(work, "node_modules", "ccbeta"))
        path = os.path.join(work, "example.mjs")
        with open(path, "w", encoding="utf-8") as f:
            f.write(code.replace("127.0.0.1:50051", target))
        return subprocess.run(["node", path], capture_output=True, text=True, timeout=120,
                              cwd=work)
    return with_server(run)


def in_cpp_sources(code):
    squash = lambda s: "\n".join(l.rstrip() for l in s.strip().splitlines())
    return any(squash(code) in squash(open(p, encoding="utf-8").read()) for p in CPP_SOURCES)


def main():
    ran = {"python": 0, "js": 0, "cpp": 0}
    failures = []
    for lang, fragment, code, line in blocks():
        if fragment or lang not in ran:
            continue
        if lang == "cpp":
            ok, why = in_cpp_sources(code), "not an excerpt of " + ", ".join(CPP_SOURCES)
        else:
            out = (run_python if lang == "python" else run_js)(code)
            ok, why = out.returncode == 0, out.stdout + out.stderr
        ran[lang] += 1
        print(f"{DOC}:{line}: {lang} {'ok' if ok else 'FAILED'}")
        if not ok:
            failures.append(f"{DOC}:{line} ({lang}):\n{why}")
    # CCBETA_DOC_LEAST="js=1": how many examples of each language the
    # document has at least (docs/API.md's by default).
    least_by = {"python": 3, "js": 2, "cpp": 2}
    if os.environ.get("CCBETA_DOC_LEAST"):
        least_by = {k: int(v) for k, v in
                    (item.split("=") for item in os.environ["CCBETA_DOC_LEAST"].split(","))}
    for lang, least in least_by.items():
        if ran[lang] < least:
            failures.append(f"only {ran[lang]} {lang} examples ran; the guide has at least {least}")
    if failures:
        print("\n\n".join(failures))
        sys.exit(1)
    print(f"every example of the guide ran: {ran}")


if __name__ == "__main__":
    main()
