"""The cluster's deployment files (deploy/cluster/, docs/CLUSTER.md
"Deploying"), checked offline as far as the tools here allow (no
Kubernetes runs on this machine): the Kubernetes manifests' structure
(a headless Service naming each pod, a StatefulSet with a volume per node
and gRPC health probes, the names that tie them together), every ccbetad
flag they and the flags file give being one ccbetad takes (its --help),
and every etcd setting of the member's defaults file being one etcd takes.

Usage: cluster_manifests_test.py CCBETAD"""

import os
import re
import subprocess
import sys
import unittest

import yaml

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
CLUSTER = os.path.join(ROOT, "deploy", "cluster")
CCBETAD = None  # from argv
ETCD = "/usr/bin/etcd"


def help_flags(command):
    """The --flags a program's --help names."""
    out = subprocess.run([command, "--help"], capture_output=True, text=True, check=False)
    return set(re.findall(r"--([a-z][a-z0-9_-]*)", out.stdout + out.stderr))


def flag_name(arg):
    return arg[2:].split("=", 1)[0]


class ManifestsTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        with open(os.path.join(CLUSTER, "k8s", "ccbetad.yaml")) as f:
            cls.docs = [d for d in yaml.safe_load_all(f) if d is not None]
        cls.by_kind = {d["kind"]: d for d in cls.docs}
        cls.ccbetad_flags = help_flags(CCBETAD)

    def test_the_kinds_are_there_once_each(self):
        self.assertEqual(sorted(d["kind"] for d in self.docs),
                         ["PodDisruptionBudget", "Service", "StatefulSet"])

    def test_the_headless_service_names_the_statefulsets_pods(self):
        service, sts = self.by_kind["Service"], self.by_kind["StatefulSet"]
        self.assertEqual(service["spec"]["clusterIP"], "None")
        self.assertEqual(sts["spec"]["serviceName"], service["metadata"]["name"])
        labels = sts["spec"]["template"]["metadata"]["labels"]
        for k, v in service["spec"]["selector"].items():
            self.assertEqual(labels.get(k), v)
        self.assertEqual(sts["spec"]["selector"]["matchLabels"], service["spec"]["selector"])
        pdb = self.by_kind["PodDisruptionBudget"]
        self.assertEqual(pdb["spec"]["selector"]["matchLabels"], service["spec"]["selector"])
        container = sts["spec"]["template"]["spec"]["containers"][0]
        named = {p["name"]: p["containerPort"] for p in container["ports"]}
        for p in service["spec"]["ports"]:
            self.assertIn(p["targetPort"], named)
        self.assertEqual(named["grpc"], 50051)

    def test_each_node_has_a_volume_of_its_own_for_its_database(self):
        sts = self.by_kind["StatefulSet"]
        claims = {c["metadata"]["name"] for c in sts["spec"]["volumeClaimTemplates"]}
        pod = sts["spec"]["template"]["spec"]
        for c in pod["containers"] + pod.get("initContainers", []):
            mounts = {m["name"]: m["mountPath"] for m in c["volumeMounts"]}
            self.assertEqual(mounts, {"data": "/var/lib/ccbeta"}, c["name"])
        self.assertEqual(claims, {"data"})
        self.assertEqual(sts["spec"]["replicas"], 3)

    def test_the_probes_ask_grpc_health_on_the_api_port(self):
        container = self.by_kind["StatefulSet"]["spec"]["template"]["spec"]["containers"][0]
        for probe in ("readinessProbe", "livenessProbe"):
            self.assertEqual(container[probe]["grpc"]["port"], 50051, probe)

    def test_every_ccbetad_flag_given_is_one_ccbetad_takes(self):
        self.assertIn("etcd", self.ccbetad_flags, "ccbetad --help lists no flags?")
        container = self.by_kind["StatefulSet"]["spec"]["template"]["spec"]["containers"][0]
        given = [flag_name(a) for a in container["args"]]
        with open(os.path.join(CLUSTER, "ccbetad-cluster.flags")) as f:
            given += [flag_name(line.strip()) for line in f if line.startswith("--")]
        self.assertGreater(len(given), 10)
        for name in given:
            self.assertIn(name, self.ccbetad_flags, f"--{name} is not a ccbetad flag")
        # The node's id and address come from the pod's own name.
        args = " ".join(container["args"])
        self.assertIn("--node_id=$(POD_NAME)", args)
        self.assertIn("--advertise=$(POD_NAME).ccbetad.$(POD_NAMESPACE).svc.cluster.local:50051",
                      args)
        env = {e["name"] for e in container["env"]}
        self.assertEqual(env, {"POD_NAME", "POD_NAMESPACE"})

    def test_every_etcd_setting_is_one_etcd_takes(self):
        etcd_flags = help_flags(ETCD)
        self.assertIn("initial-cluster", etcd_flags, "etcd --help lists no flags?")
        with open(os.path.join(CLUSTER, "etcd.default")) as f:
            settings = [line.split("=", 1)[0] for line in f if line.startswith("ETCD_")]
        self.assertGreater(len(settings), 5)
        for s in settings:
            flag = s[len("ETCD_"):].lower().replace("_", "-")
            self.assertIn(flag, etcd_flags, f"{s} is not an etcd setting")


if __name__ == "__main__":
    CCBETAD = sys.argv.pop(1)
    unittest.main()
