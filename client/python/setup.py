"""Generates the gRPC stubs into the built package (pyproject.toml has the rest).

The stubs are not in the source tree: they come from proto/ccbeta/v1/ccbeta.proto
(two folders up, as in a checkout), with Debian's protoc and grpc_python_plugin,
the same generators the CMake build uses.
"""

import os
import shutil
import subprocess

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = os.path.dirname(os.path.abspath(__file__))
PROTO_ROOT = os.path.normpath(os.path.join(HERE, "..", "..", "proto"))
PROTO = "ccbeta/v1/ccbeta.proto"


class BuildPyWithStubs(build_py):
    def run(self):
        super().run()
        if not os.path.exists(os.path.join(PROTO_ROOT, PROTO)):
            raise SystemExit(f"ccbeta: {PROTO} not found under {PROTO_ROOT}: build from a "
                             "checkout of the ccbeta repository (pip install client/python)")
        protoc = shutil.which("protoc")
        plugin = shutil.which("grpc_python_plugin")
        if protoc is None or plugin is None:
            raise SystemExit("ccbeta: protoc and grpc_python_plugin are needed to build the "
                             "stubs (apt-get install protobuf-compiler protobuf-compiler-grpc)")
        subprocess.check_call([protoc, f"--proto_path={PROTO_ROOT}",
                               f"--python_out={self.build_lib}", f"--grpc_out={self.build_lib}",
                               f"--plugin=protoc-gen-grpc={plugin}", PROTO])


setup(cmdclass={"build_py": BuildPyWithStubs})
