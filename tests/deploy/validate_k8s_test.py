#!/usr/bin/env python3
"""The manifest validator catches what it claims to: each case breaks one thing in a copy of
deploy/k8s and expects validate_k8s.py to fail naming it; the unbroken copy passes.

Usage: validate_k8s_test.py K8S_DIR SERVER_CONFIG_JSON
"""
import shutil
import sys
import tempfile
import unittest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validate_k8s  # noqa: E402  (beside this file)

K8S_DIR = SERVER_CONFIG = None


def run_validator(k8s_dir):
    problems, _ = validate_k8s.validate(k8s_dir, SERVER_CONFIG)
    return (1 if problems else 0), "\n".join(problems)


class ValidatorCatchesBreakage(unittest.TestCase):
    def broken(self, file, old, new, expected):
        """Replaces `old` by `new` in `file` of a copy and expects a failure mentioning `expected`."""
        with tempfile.TemporaryDirectory() as tmp:
            copy = Path(tmp) / "k8s"
            shutil.copytree(K8S_DIR, copy)
            text = (copy / file).read_text()
            self.assertIn(old, text, f"{file} no longer contains the text this case edits")
            (copy / file).write_text(text.replace(old, new, 1))
            code, output = run_validator(copy)
            self.assertNotEqual(code, 0, output)
            self.assertIn(expected, output)

    def test_original_passes(self):
        code, output = run_validator(K8S_DIR)
        self.assertEqual(code, 0, output)

    def test_misspelt_field(self):
        self.broken("deployment.yaml", "readinessProbe:", "readinesProbe:", "unknown field 'readinesProbe'")

    def test_wrong_type(self):
        self.broken("deployment.yaml", "replicas: 2", "replicas: two", "expected int")

    def test_missing_required_field(self):
        self.broken("deployment.yaml", "          image: apbr-server", "          imagex: apbr-server",
                    "unknown field 'imagex'")
        self.broken("service.yaml", "      port: 80\n", "", "port")

    def test_no_gpu(self):
        self.broken("deployment.yaml", "nvidia.com/gpu: 1", "example.com/other: 1", "nvidia.com/gpu")

    def test_probe_path(self):
        self.broken("deployment.yaml", "path: /healthz", "path: /", "not /healthz")

    def test_short_websocket_timeout(self):
        self.broken("ingress.yaml", 'proxy-read-timeout: "3600"', 'proxy-read-timeout: "60"', "shorter than")

    def test_no_affinity(self):
        self.broken("ingress.yaml", "affinity: cookie", "affinity: none", "cookie session affinity")

    def test_unknown_config_key(self):
        self.broken("configmap.yaml", '"log_level"', '"log_levels"', "'log_levels' is not a key")

    def test_loopback_bind(self):
        self.broken("configmap.yaml", '"bind": "0.0.0.0"', '"bind": "127.0.0.1"', "loopback")

    def test_scrape_port(self):
        self.broken("deployment.yaml", 'prometheus.io/port: "8080"', 'prometheus.io/port: "9090"',
                    "prometheus.io/port")

    def test_service_selector(self):
        self.broken("service.yaml", "    app.kubernetes.io/name: apbr-server\n  ports",
                    "    app.kubernetes.io/name: other\n  ports", "matches no pod")

    def test_unlisted_manifest(self):
        self.broken("kustomization.yaml", "  - service.yaml\n", "", "does not list service.yaml")


if __name__ == "__main__":
    K8S_DIR, SERVER_CONFIG = Path(sys.argv[1]), Path(sys.argv[2])
    unittest.main(argv=sys.argv[:1], verbosity=1)
