#!/usr/bin/env python3
"""Checks hippo's Kubernetes manifests offline, without a cluster.

  python3 deploy/k8s/check.py [--bin-dir target/debug] [--kubernetes-version 1.32.0] [--kubectl kubectl]
                              [--manifests deploy/k8s]

It renders the base and every overlay with `kubectl kustomize` (kubectl's built-in kustomize; with no
kubectl it checks base/*.yaml as written and says that the overlays were not rendered), then:
- validates every resource against the pinned Kubernetes schema, strictly (unknown fields are errors),
  with the PyPI package kubernetes-validate (`pip install kubernetes-validate==1.37.0`);
- checks what a schema cannot: every flag a container passes and every HIPPO_* variable it sets is one
  its image's binaries document in their --help (run from --bin-dir), exec probes run a binary the
  image has, the learner's --config preset exists, each Service selects pods and names their ports,
  and each Secret a pod reads is one deploy/README.md tells how to create;
- and, as a control, that the validator refuses a resource with a misspelt field.
Exit status 0 when every check passes; each failure is printed with the resource it concerns.
"""

import argparse
import copy
import os
import re
import shutil
import subprocess
import sys

import yaml
import kubernetes_validate

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
# What deploy/build-images.sh puts in each image, and the subcommand a container's args start with.
IMAGE_BINARIES = {
    "replay": [("hippo-replay", []), ("hippo-health", [])],
    "learner": [("hippo-learner", []), ("hippo", []), ("hippo-health", [])],
    "actor": [("hippo-actor", ["run"]), ("hippo-health", [])],
}
ENTRYPOINT = {"replay": "hippo-replay", "learner": "hippo-learner", "actor": "hippo-actor"}
SECRETS = {"hippo-token", "hippo-tls"}
LAYOUTS = ["base", "overlays/cluster", "overlays/cluster-gpu"]


def render(kubectl, manifests, layout):
    out = subprocess.run([kubectl, "kustomize", os.path.join(manifests, layout)], capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"kubectl kustomize {layout} failed:\n{out.stderr}")
    return [d for d in yaml.safe_load_all(out.stdout) if d]


def as_written(manifests):
    docs = []
    for name in sorted(os.listdir(os.path.join(manifests, "base"))):
        if name.endswith(".yaml") and name != "kustomization.yaml":
            with open(os.path.join(manifests, "base", name)) as f:
                docs += [d for d in yaml.safe_load_all(f) if d]
    return docs


def help_text(bin_dir, cache={}):
    def get(binary, sub):
        key = (binary, tuple(sub))
        if key not in cache:
            path = os.path.join(bin_dir, binary)
            out = subprocess.run([path, *sub, "--help"], capture_output=True, text=True)
            if out.returncode != 0:
                raise SystemExit(f"{path} {' '.join(sub)} --help failed: {out.stderr.strip()}")
            cache[key] = out.stdout
        return cache[key]

    return get


def role_of(image):
    m = re.search(r"hippo/(replay|learner|actor)(:|@|$)", image)
    return m.group(1) if m else None


def pod_specs(docs):
    for d in docs:
        if d["kind"] in ("Deployment", "StatefulSet"):
            yield d, d["spec"]["template"]


def check_semantics(layout, docs, get_help, problems):
    def fail(doc, msg):
        problems.append(f"{layout}: {doc['kind']}/{doc['metadata']['name']}: {msg}")

    with open(os.path.join(ROOT, "deploy", "README.md")) as f:
        readme = f.read()
    for doc, template in pod_specs(docs):
        spec = template["spec"]
        for c in spec["containers"]:
            role = role_of(c["image"])
            if role is None:
                fail(doc, f"container {c['name']}: image {c['image']} is not one of hippo's")
                continue
            binaries = IMAGE_BINARIES[role]
            entry_sub = next(sub for b, sub in binaries if b == ENTRYPOINT[role])
            args = c.get("args", [])
            if args[: len(entry_sub)] != entry_sub:
                fail(doc, f"{ENTRYPOINT[role]} needs the subcommand {entry_sub} first, got {args[:1]}")
            entry_help = get_help(ENTRYPOINT[role], entry_sub)
            for a in args[len(entry_sub):]:
                flag = a.split("=", 1)[0]
                if not flag.startswith("--") or not re.search(rf"(^|\s|,){re.escape(flag)}[\s=<]", entry_help):
                    fail(doc, f"{ENTRYPOINT[role]} {' '.join(entry_sub)} has no flag {flag}")
                if flag == "--config":
                    preset = a.split("=", 1)[1]
                    if not os.path.isfile(os.path.join(ROOT, preset)):
                        fail(doc, f"--config {preset}: no such preset in the repository")
            all_help = "".join(get_help(b, sub) for b, sub in binaries)
            for e in c.get("env", []):
                if e["name"].startswith("HIPPO_") and e["name"] not in all_help:
                    fail(doc, f"{e['name']}: none of {[b for b, _ in binaries]} reads it")
                ref = e.get("valueFrom", {}).get("secretKeyRef")
                if ref and ref["name"] not in SECRETS:
                    fail(doc, f"{e['name']} reads Secret {ref['name']}, which no instruction creates")
            for probe in ("readinessProbe", "livenessProbe"):
                cmd = c.get(probe, {}).get("exec", {}).get("command")
                if cmd and os.path.basename(cmd[0]) not in [b for b, _ in binaries]:
                    fail(doc, f"{probe} runs {cmd[0]}, which the {role} image does not have")
        for v in spec.get("volumes", []):
            name = v.get("secret", {}).get("secretName")
            if name and name not in SECRETS:
                fail(doc, f"volume {v['name']} reads Secret {name}, which no instruction creates")
    for name in SECRETS:
        if f"secret generic {name}" not in readme:
            problems.append(f"deploy/README.md does not say how to create the Secret {name}")
    pods = [(t["metadata"].get("labels", {}), t["spec"]) for _, t in pod_specs(docs)]
    for svc in (d for d in docs if d["kind"] == "Service"):
        sel = svc["spec"].get("selector", {})
        matched = [s for labels, s in pods if sel and all(labels.get(k) == v for k, v in sel.items())]
        if not matched:
            fail(svc, f"selector {sel} matches no pod template")
            continue
        names = {p.get("name") for s in matched for c in s["containers"] for p in c.get("ports", [])}
        for port in svc["spec"]["ports"]:
            target = port.get("targetPort")
            if isinstance(target, str) and target not in names:
                fail(svc, f"targetPort {target} is not a named port of the pods it selects")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bin-dir", default=os.path.join(ROOT, "target", "debug"))
    p.add_argument("--kubernetes-version", default="1.32.0")
    p.add_argument("--kubectl", default="kubectl")
    p.add_argument("--manifests", default=HERE, help="the folder with base/, overlays/ and components/")
    a = p.parse_args()
    kubectl = shutil.which(a.kubectl)
    if kubectl:
        layouts = [(name, render(kubectl, a.manifests, name)) for name in LAYOUTS]
    else:
        print(f"check: {a.kubectl} not found: checking base/*.yaml as written; the overlays are NOT rendered")
        layouts = [("base (as written)", as_written(a.manifests))]
    get_help = help_text(a.bin_dir)
    problems = []
    for name, docs in layouts:
        for d in docs:
            try:
                kubernetes_validate.validate(d, a.kubernetes_version, strict=True)
            except kubernetes_validate.ValidationError as e:
                problems.append(f"{name}: {d['kind']}/{d['metadata']['name']}: {e.message}")
        check_semantics(name, docs, get_help, problems)
        print(f"check: {name}: {len(docs)} resources ({', '.join(sorted({d['kind'] for d in docs}))})")
    # The control: a misspelt field must be refused, or the strict validation above proved nothing.
    workload = next(d for _, docs in layouts for d in docs if d["kind"] == "Deployment")
    broken = copy.deepcopy(workload)
    broken["spec"]["replicaz"] = broken["spec"].pop("replicas", 1)
    try:
        kubernetes_validate.validate(broken, a.kubernetes_version, strict=True)
        problems.append("the validator accepted spec.replicaz: strict validation is not working")
    except kubernetes_validate.ValidationError:
        pass
    for line in problems:
        print(f"check: FAIL {line}", file=sys.stderr)
    if problems:
        return 1
    print(f"check: every resource valid against Kubernetes {a.kubernetes_version} (strict), and consistent "
          "with the binaries and the docs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
