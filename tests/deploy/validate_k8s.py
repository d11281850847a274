#!/usr/bin/env python3
"""Validates deploy/k8s: every manifest against the Kubernetes API schema, then the properties
the deployment depends on.

The schema is the one python3-kubernetes (Debian) generates its models from: each model's
attribute_map names the fields the API accepts and openapi_types their types, so a misspelt or
misplaced key (`readinesProbe`, `limits` one level too high) is an error here, as it is for
`kubectl apply --validate=strict`, and required fields are checked by the models' constructors.
No cluster and no network are needed.

Usage: validate_k8s.py K8S_DIR SERVER_CONFIG_JSON
"""
import json
import re
import sys
from pathlib import Path

import yaml
from kubernetes import client

errors = []


def error(where, message):
    errors.append(f"{where}: {message}")


PRIMITIVES = {
    "str": (str,),
    "bool": (bool,),
    "int": (int,),
    "float": (int, float),
    # IntOrString and resource quantities are "object" in the generated models.
    "object": (int, str, float, dict, list, bool),
    "datetime": (str,),
    "date": (str,),
}


# Resource quantities are int-or-string in the API; the generated models type them as strings.
QUANTITIES = {("V1ResourceRequirements", "limits"), ("V1ResourceRequirements", "requests"),
              ("V1EmptyDirVolumeSource", "size_limit")}


def check(value, type_name, where):
    """Checks `value` (parsed YAML) against the model type `type_name`; returns nothing."""
    if value is None:
        return
    if type_name.startswith("list["):
        if not isinstance(value, list):
            return error(where, f"expected a list, got {type(value).__name__}")
        for i, item in enumerate(value):
            check(item, type_name[5:-1], f"{where}[{i}]")
        return
    if type_name.startswith("dict("):
        if not isinstance(value, dict):
            return error(where, f"expected a map, got {type(value).__name__}")
        value_type = type_name[5:-1].split(", ", 1)[1]
        for key, item in value.items():
            if not isinstance(key, str):
                error(where, f"map key {key!r} is not a string")
            check(item, value_type, f"{where}.{key}")
        return
    if type_name in PRIMITIVES:
        # YAML's bool is an int in Python: keep them apart.
        if isinstance(value, bool) and type_name in ("int", "float"):
            return error(where, f"expected {type_name}, got a boolean")
        if not isinstance(value, PRIMITIVES[type_name]):
            error(where, f"expected {type_name}, got {type(value).__name__} {value!r}")
        return
    model = getattr(client.models, type_name, None)
    if model is None:
        return error(where, f"unknown schema type {type_name}")
    if not isinstance(value, dict):
        return error(where, f"expected a {type_name} object, got {type(value).__name__}")
    by_json_name = {json_name: attr for attr, json_name in model.attribute_map.items()}
    kwargs = {}
    for key, item in value.items():
        attr = by_json_name.get(key)
        if attr is None:
            error(where, f"unknown field '{key}' in {type_name} (known: {', '.join(sorted(by_json_name))})")
            continue
        item_type = model.openapi_types[attr]
        if (type_name, attr) in QUANTITIES:
            item_type = item_type.replace("str)", "object)") if item_type.startswith("dict(") else "object"
        check(item, item_type, f"{where}.{key}")
        kwargs[attr] = item
    # The constructor checks required fields and enumerations of the generated model.
    try:
        model(**kwargs)
    except (ValueError, TypeError) as e:
        error(where, f"{type_name}: {e}")


def model_for(document):
    api_version = document.get("apiVersion", "")
    kind = document.get("kind", "")
    version = api_version.split("/")[-1]
    name = "V" + version[1:] + kind if version.startswith("v") else None
    model = getattr(client.models, name, None) if name else None
    if model is None or model.attribute_map.get("kind") != "kind":
        return None
    return name


def load_manifests(k8s_dir):
    documents = []  # (file, document)
    kustomization = None
    for path in sorted(k8s_dir.glob("*.yaml")):
        for document in yaml.safe_load_all(path.read_text()):
            if document is None:
                continue
            if document.get("kind") == "Kustomization":
                kustomization = (path, document)
                continue
            documents.append((path.name, document))
    return documents, kustomization


def find(documents, kind):
    found = [d for _, d in documents if d.get("kind") == kind]
    if len(found) != 1:
        error(kind, f"expected exactly one {kind}, found {len(found)}")
        return {}
    return found[0]


def duration_seconds(text, where):
    if not re.fullmatch(r"[0-9]+", str(text)):
        error(where, f"'{text}' is not a whole number of seconds")
        return 0
    return int(text)


def container_port(container, port, where):
    """The number of `port` (a name or a number) among the container's ports."""
    ports = container.get("ports") or []
    for p in ports:
        if port == p.get("name") or port == p.get("containerPort"):
            return p.get("containerPort")
    error(where, f"port {port!r} is not a port of container '{container.get('name')}'")
    return None


def check_deployment(documents, server_config_file):
    deployment = find(documents, "Deployment")
    service = find(documents, "Service")
    ingress = find(documents, "Ingress")
    config_map = find(documents, "ConfigMap")
    if not (deployment and service and ingress and config_map):
        return
    pod = deployment["spec"]["template"]
    pod_spec = pod["spec"]
    containers = pod_spec.get("containers") or []
    server = next((c for c in containers if "apbr-server" in c.get("image", "")), None)
    if server is None:
        return error("Deployment", "no container runs the apbr-server image")

    # Labels tie the Deployment, its pods and the Service together.
    labels = pod["metadata"].get("labels") or {}
    for key, value in (deployment["spec"]["selector"].get("matchLabels") or {}).items():
        if labels.get(key) != value:
            error("Deployment", f"selector {key}={value} does not match the pod template's labels")
    for key, value in (service["spec"].get("selector") or {}).items():
        if labels.get(key) != value:
            error("Service", f"selector {key}={value} matches no pod of the Deployment")

    # One GPU per pod, as a limit (extended resources cannot be overcommitted).
    limits = (server.get("resources") or {}).get("limits") or {}
    if int(limits.get("nvidia.com/gpu", 0)) < 1:
        error("Deployment", "the server container does not request nvidia.com/gpu in resources.limits")
    env = {e["name"]: e.get("value") for e in server.get("env") or []}
    capabilities = set((env.get("NVIDIA_DRIVER_CAPABILITIES") or "").split(","))
    if "graphics" not in capabilities and "all" not in capabilities:
        error("Deployment", "NVIDIA_DRIVER_CAPABILITIES lacks 'graphics': EGL would find no NVIDIA driver")

    # Probes on /healthz at a port of the container.
    for probe_name in ("readinessProbe", "livenessProbe"):
        probe = (server.get(probe_name) or {}).get("httpGet")
        if not probe:
            error("Deployment", f"no {probe_name} with httpGet")
            continue
        if probe.get("path") != "/healthz":
            error("Deployment", f"{probe_name} checks {probe.get('path')!r}, not /healthz")
        container_port(server, probe.get("port"), f"Deployment {probe_name}")

    # The server config: keys the server knows, listening where the pod's port is.
    args = server.get("args") or []
    if "--config" not in args or args.index("--config") + 1 >= len(args):
        return error("Deployment", "the server is not started with --config FILE")
    config_path = args[args.index("--config") + 1]
    mounts = {m["mountPath"]: m for m in server.get("volumeMounts") or []}
    volumes = {v["name"]: v for v in pod_spec.get("volumes") or []}
    config_dir, config_name = config_path.rsplit("/", 1)
    mount = mounts.get(config_dir)
    if mount is None or (volumes.get(mount["name"], {}).get("configMap") or {}).get("name") != config_map["metadata"]["name"]:
        error("Deployment", f"{config_dir} is not the ConfigMap {config_map['metadata']['name']} mounted")
    text = (config_map.get("data") or {}).get(config_name)
    if text is None:
        return error("ConfigMap", f"no key '{config_name}' (the file --config names)")
    try:
        config = json.loads(text)
    except json.JSONDecodeError as e:
        return error("ConfigMap", f"{config_name} is not JSON: {e}")
    reference = json.loads(Path(server_config_file).read_text())
    for key, value in config.items():
        if key not in reference:
            error("ConfigMap", f"{config_name}: '{key}' is not a key of {server_config_file}")
        elif type(value) is not type(reference[key]) and not (
            isinstance(value, (int, float)) and isinstance(reference[key], (int, float))
            and not isinstance(value, bool)
        ):
            error("ConfigMap", f"{config_name}: '{key}' is {type(value).__name__}, the server expects "
                               f"{type(reference[key]).__name__}")
    if config.get("bind") in ("127.0.0.1", "localhost", "::1"):
        error("ConfigMap", "the server binds the loopback address: nothing outside the pod reaches it")
    port = config.get("port", reference.get("port"))
    if container_port(server, port, "ConfigMap port") is None:
        pass
    data_mounts = [m["mountPath"] for m in server.get("volumeMounts") or [] if m["name"] != mount["name"]] if mount else []
    for root in config.get("data_roots") or []:
        if not any(root == p or root.startswith(p.rstrip("/") + "/") for p in data_mounts):
            error("ConfigMap", f"data root {root} is on no volume mounted in the server container")

    # Prometheus scrape annotations on the pods, pointing at the metrics endpoint.
    annotations = pod["metadata"].get("annotations") or {}
    if annotations.get("prometheus.io/scrape") != "true":
        error("Deployment", "pods lack the annotation prometheus.io/scrape: \"true\"")
    if str(annotations.get("prometheus.io/port")) != str(port):
        error("Deployment", f"prometheus.io/port is {annotations.get('prometheus.io/port')!r}, the server listens on {port}")
    if annotations.get("prometheus.io/path", "/metrics") != "/metrics":
        error("Deployment", "prometheus.io/path is not /metrics")

    # The Service reaches the server's port; the Ingress reaches the Service.
    service_ports = service["spec"].get("ports") or []
    for p in service_ports:
        if container_port(server, p.get("targetPort", p.get("port")), "Service targetPort") not in (port, None):
            error("Service", f"port {p.get('name')} does not lead to the server's port {port}")
    spec = ingress["spec"]
    if spec.get("ingressClassName") != "nginx":
        error("Ingress", "ingressClassName is not nginx (the annotations below are ingress-nginx's)")
    for rule in spec.get("rules") or []:
        for path in (rule.get("http") or {}).get("paths") or []:
            backend = path["backend"]["service"]
            if backend["name"] != service["metadata"]["name"]:
                error("Ingress", f"backend {backend['name']} is not the Service {service['metadata']['name']}")
            wanted = backend["port"].get("name", backend["port"].get("number"))
            if not any(wanted in (p.get("name"), p.get("port")) for p in service_ports):
                error("Ingress", f"backend port {wanted!r} is not a port of the Service")
    annotations = ingress["metadata"].get("annotations") or {}
    prefix = "nginx.ingress.kubernetes.io/"
    idle = float(config.get("idle_timeout_s", reference.get("idle_timeout_s", 0)))
    for name in ("proxy-read-timeout", "proxy-send-timeout"):
        value = annotations.get(prefix + name)
        if value is None:
            error("Ingress", f"no {prefix}{name}: ingress-nginx closes WebSockets idle for 60 s")
        elif duration_seconds(value, f"Ingress {name}") < idle:
            error("Ingress", f"{name} {value} s is shorter than the server's idle_timeout_s {idle:g}")
    if annotations.get(prefix + "affinity") != "cookie":
        error("Ingress", "no cookie session affinity: a browser's requests could reach different replicas")
    body = annotations.get(prefix + "proxy-body-size")
    if body is not None:
        match = re.fullmatch(r"([0-9]+)([kKmMgG]?)", body)
        scale = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30}[match.group(2).lower()] if match else 0
        if not match or int(match.group(1)) * scale < int(config.get("max_message_bytes", 0)):
            error("Ingress", f"proxy-body-size {body} is below the server's max_message_bytes")

    # Runs as the image's unprivileged user.
    security = pod_spec.get("securityContext") or {}
    if not security.get("runAsNonRoot"):
        error("Deployment", "the pod does not require runAsNonRoot")


def validate(k8s_dir, server_config_file):
    """All problems found in the manifests of `k8s_dir`, one line each (empty: valid)."""
    errors.clear()
    documents, kustomization = load_manifests(Path(k8s_dir))
    if not documents:
        error(str(k8s_dir), "no manifests")
    for file, document in documents:
        where = f"{file} {document.get('kind')}/{(document.get('metadata') or {}).get('name')}"
        model = model_for(document)
        if model is None:
            error(where, f"unknown apiVersion/kind {document.get('apiVersion')}/{document.get('kind')}")
            continue
        check(document, model, where)
    if kustomization:
        path, k = kustomization
        listed = set(k.get("resources") or [])
        present = {file for file, _ in documents}
        for missing in sorted(listed - present):
            error(path.name, f"lists {missing}, which holds no manifest")
        for unlisted in sorted(present - listed):
            error(path.name, f"does not list {unlisted}")
    check_deployment(documents, server_config_file)
    return list(errors), len(documents)


def main():
    if len(sys.argv) != 3:
        print(__doc__)
        return 2
    problems, count = validate(sys.argv[1], sys.argv[2])
    for e in problems:
        print("error:", e)
    print(f"validate_k8s: {count} manifests, {len(problems)} errors")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
