"""The C++ sources of a tree, for the checks in .ci/: every .cc, .h, .cpp and
.hpp file, as paths relative to the root with '/' separators, in sorted
order. Build trees, hidden folders, node_modules and var/ are not sources."""

import os
import re

SOURCE = re.compile(r"\.(cc|h|cpp|hpp)$")
NOT_SOURCES = ("node_modules", "var")


def cxx_sources(root, skip=()):
    """Yields the sources under `root`, leaving out the top-level folders in
    `skip` as well."""
    for folder, dirs, files in os.walk(root):
        rel = os.path.relpath(folder, root)
        dirs[:] = sorted(d for d in dirs
                         if not d.startswith((".", "build")) and d not in NOT_SOURCES and
                         not (rel == "." and d in skip))
        for name in sorted(files):
            if SOURCE.search(name):
                yield os.path.normpath(os.path.join(rel, name)).replace(os.sep, "/")
