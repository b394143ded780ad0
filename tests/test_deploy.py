"""deploy/: every file parses, and the fields that matter agree with the code — the image, the
commands the manifests run, the ports (``services.metrics_port`` / ``grpc_port``) and the
metric names the Grafana dashboard queries (``services.api.metrics.METRIC_FAMILIES``)."""

from __future__ import annotations

import copy
import json
import re
import shlex
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

from sagmcs.config import PRESETS, load_config, preset
from services.api.metrics import METRIC_FAMILIES, MetricsExporter

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
IMAGE = "sagmcs:latest"
#: The CUDA build of the image, for the KubeRay group that gives the learner a GPU.
IMAGE_CUDA = "sagmcs:cuda"
SERVICES = preset("paper").services
METRICS_PORT, GRPC_PORT = SERVICES.metrics_port, SERVICES.grpc_port
RAY_PORTS = {6379, 8265}


def _yaml_docs(path: Path) -> list:
    with open(path, encoding="utf-8") as f:
        return [doc for doc in yaml.safe_load_all(f) if doc is not None]


def _by_kind(path: Path) -> dict:
    docs = _yaml_docs(path)
    kinds = [doc["kind"] for doc in docs]
    assert len(kinds) == len(set(kinds)), f"{path.name}: one document per kind, got {kinds}"
    return {doc["kind"]: doc for doc in docs}


# ------------------------------------------------------------------------------ every file

def test_every_yaml_and_json_file_parses():
    yamls = sorted(p for p in DEPLOY.rglob("*") if p.suffix in (".yaml", ".yml"))
    jsons = sorted(DEPLOY.rglob("*.json"))
    names = {p.relative_to(DEPLOY).as_posix() for p in yamls + jsons}
    assert {"ray-cluster.yaml", "ray-cluster-aws.yaml", "kuberay/raycluster.yaml", "kuberay/rayjob.yaml",
            "prometheus/prometheus.yml", "grafana/sagmcs-dashboard.json"} <= names
    for path in yamls:
        docs = _yaml_docs(path)
        assert docs and all(isinstance(d, dict) for d in docs), path
    for path in jsons:
        assert isinstance(json.loads(path.read_text(encoding="utf-8")), dict), path


def test_readme_covers_every_file():
    readme = (DEPLOY / "README.md").read_text(encoding="utf-8")
    for path in DEPLOY.rglob("*"):
        if path.is_file() and path.name != "README.md":
            assert path.name in readme, f"deploy/README.md does not mention {path.name}"


# ------------------------------------------------------------------------------ Dockerfile

def _dockerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    text = (DEPLOY / "Dockerfile").read_text(encoding="utf-8")
    instructions, current = [], ""
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped or (stripped.startswith("#") and not current.endswith("\\")):
            continue
        if stripped.startswith("#"):
            continue  # a comment inside a continued instruction
        current = f"{current[:-1]} {stripped}" if current.endswith("\\") else stripped
        if not current.endswith("\\"):
            word, _, rest = current.partition(" ")
            instructions.append((word.upper(), " ".join(rest.split())))
            current = ""
    assert not current, "Dockerfile ends inside a continued line"
    return instructions


def test_dockerfile_base_install_user_entrypoint_and_ports():
    instrs = _dockerfile()
    ops = [op for op, _ in instrs]
    assert instrs[0] == ("FROM", "python:3.11-slim")
    assert ops.count("FROM") == 1

    # The project installed with the CPU-torch constraints, after those files were copied in.
    install = [i for i, (op, args) in enumerate(instrs)
               if op == "RUN" and re.search(r"pip install -c constraints-cpu\.txt '\.\[deploy\]'(\s|$)",
                                            args)]
    assert len(install) == 1, "one RUN with `pip install -c constraints-cpu.txt '.[deploy]'`"
    assert "import onnx, onnxruntime, onnxscript" in instrs[install[0]][1]
    copied = set()
    for op, args in instrs[:install[0]]:
        if op == "COPY":
            copied.update(Path(a).name for a in args.split()[:-1] if not a.startswith("--"))
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    needed = {"pyproject.toml", "constraints-cpu.txt", pyproject["project"]["readme"]}
    needed |= {pkg.rstrip("*") for pkg in pyproject["tool"]["setuptools"]["packages"]["find"]["include"]}
    assert needed <= copied, f"not copied before the install: {needed - copied}"
    assert all((ROOT / name).exists() for name in copied), "COPY names a path the repo lacks"
    assert "torch==2.13.0" in (ROOT / "constraints-cpu.txt").read_text()
    args = dict(a.split("=", 1) for op, a in instrs if op == "ARG")
    assert args["TORCH_INDEX"] == "https://download.pytorch.org/whl/cpu", \
        "the CPU index by default, so the pin gets the CPU wheel"
    assert args["TORCH_CUDA"] == "0"
    env = " ".join(args for op, args in instrs if op == "ENV")
    assert "PIP_EXTRA_INDEX_URL=${TORCH_INDEX}" in env

    users = [args for op, args in instrs if op == "USER"]
    assert users and users[-1].split(":")[0] not in ("root", "0"), "runs as a non-root user"
    assert ops.index("USER") > install[0]

    entry = [args for op, args in instrs if op == "ENTRYPOINT"]
    assert len(entry) == 1 and json.loads(entry[0]) == ["sagmcs"]
    assert "sagmcs" in pyproject["project"]["scripts"]

    exposed = {int(p.split("/")[0]) for op, args in instrs if op == "EXPOSE" for p in args.split()}
    assert {METRICS_PORT, GRPC_PORT} <= exposed
    for op, args in instrs:
        if op == "HEALTHCHECK":
            assert f":{METRICS_PORT}/metrics" in args


def test_dockerfile_documents_the_image_tag_the_manifests_use():
    text = (DEPLOY / "Dockerfile").read_text(encoding="utf-8")
    assert f"docker build -f deploy/Dockerfile -t {IMAGE} ." in text


# ------------------------------------------------------------------------------ Ray launcher

def test_ray_cluster_launcher_config():
    cfg = _yaml_docs(DEPLOY / "ray-cluster.yaml")
    assert len(cfg) == 1
    cfg = cfg[0]
    assert cfg["cluster_name"] == "sagmcs"
    assert cfg["provider"]["type"] in ("local", "aws")
    text = (DEPLOY / "ray-cluster.yaml").read_text(encoding="utf-8")
    assert "PLACEHOLDER" in text and "sagmcs train --address auto" in text

    head = " && ".join(cfg["head_start_ray_commands"])
    assert re.search(r"ray start --head --port=6379\b", head)
    assert re.search(r"--object-store-memory=\d+", head)
    worker = " && ".join(cfg["worker_start_ray_commands"])
    assert re.search(r"ray start --address=\$RAY_HEAD_IP:6379\b", worker)
    assert re.search(r"--object-store-memory=\d+", worker)
    setup = " && ".join(cfg["setup_commands"] + cfg.get("head_setup_commands", [])
                        + cfg.get("worker_setup_commands", []))
    assert re.search(r"pip install .*-c constraints-cpu\.txt \.(\s|$)", setup)
    # The checkout the setup commands install is the one `ray up` (run at the repo root) mounts.
    assert "." in cfg["file_mounts"].values()


@pytest.mark.parametrize("name", ["ray-cluster.yaml", "ray-cluster-aws.yaml"])
def test_ray_cluster_launcher_config_passes_rays_own_validation(name):
    from ray.autoscaler._private.util import prepare_config, validate_config

    cfg = _yaml_docs(DEPLOY / name)[0]
    prepared = prepare_config(copy.deepcopy(cfg))
    validate_config(prepared)
    assert prepared["head_node_type"] in prepared["available_node_types"]


CPU_INDEX, CUDA_INDEX = "https://download.pytorch.org/whl/cpu", "https://download.pytorch.org/whl/cu126"
INSTALL = r"pip install --quiet --extra-index-url (\S+) -c constraints-cpu\.txt \.(\s|$)"


def test_ray_cluster_on_premises_installs_the_cuda_wheel_where_a_gpu_driver_is():
    setup = _yaml_docs(DEPLOY / "ray-cluster.yaml")[0]["setup_commands"]
    install = next(c for c in setup if "pip install" in c)
    assert re.search(INSTALL, install).group(1) == "$TORCH_INDEX"
    for driver, index in ((True, CUDA_INDEX), (False, CPU_INDEX)):     # the shell picks it
        choose = install.split("cd ~/sagmcs")[0].replace("command -v nvidia-smi > /dev/null",
                                                         "true" if driver else "false")
        out = subprocess.run(["bash", "-c", choose + ' echo "$TORCH_INDEX"'],
                             capture_output=True, text=True, check=True).stdout.strip()
        assert out == index


def test_ray_cluster_aws_has_one_gpu_node_type_for_the_learner_with_the_cuda_wheel():
    from ray.autoscaler._private.util import prepare_config

    cfg = prepare_config(copy.deepcopy(_yaml_docs(DEPLOY / "ray-cluster-aws.yaml")[0]))
    types = cfg["available_node_types"]
    gpu = [name for name, t in types.items() if t["resources"].get("GPU")]
    assert gpu == ["learner_gpu"] and types["learner_gpu"]["resources"]["GPU"] == 1
    # one GPU node for the learner, up to one per learner of a group (--num-learners)
    assert types["learner_gpu"]["min_workers"] == 1 < types["learner_gpu"]["max_workers"]
    assert types["rollout"]["min_workers"] >= 1 and not types["head"]["resources"].get("GPU")
    # A node type's worker_setup_commands replace the merged setup: the GPU node's list must make
    # the virtualenv itself, then install from the CUDA index and check that torch sees the GPU.
    own = types["learner_gpu"]["worker_setup_commands"]
    assert own[0] == cfg["setup_commands"][0] and "python3 -m venv" in own[0]
    assert [m.group(1) for c in own if (m := re.search(INSTALL, c))] == [CUDA_INDEX]
    assert any("torch.cuda.is_available()" in c for c in own)
    for where in ("head_setup_commands", "worker_setup_commands"):      # every other node: CPU
        assert [m.group(1) for c in cfg[where] if (m := re.search(INSTALL, c))] == [CPU_INDEX]
    assert {"head", "rollout"} == {n for n in types if "worker_setup_commands" not in types[n]}


# ------------------------------------------------------------------------------ KubeRay

def _containers(spec: dict) -> list[tuple[str, dict, dict]]:
    """(group, pod template, container) of the Ray containers of a RayCluster spec."""
    groups = [("head", spec["headGroupSpec"])]
    groups += [(g["groupName"], g) for g in spec["workerGroupSpecs"]]
    return [(name, g["template"], c) for name, g in groups for c in g["template"]["spec"]["containers"]]


def _check_cluster_spec(spec: dict, where: str) -> None:
    head_labels = spec["headGroupSpec"]["template"]["metadata"]["labels"]
    assert isinstance(spec.get("rayVersion"), str)
    assert spec["workerGroupSpecs"], f"{where}: a worker group"
    for group in [spec["headGroupSpec"], *spec["workerGroupSpecs"]]:
        params = group.get("rayStartParams", {})
        assert all(isinstance(v, str) for v in params.values()), \
            f"{where}: rayStartParams values must be strings (map[string]string)"
        assert re.fullmatch(r"\d+", params.get("object-store-memory", "")), \
            f"{where}: cap the object store"
    for group in spec["workerGroupSpecs"]:
        assert group["minReplicas"] <= group["replicas"] <= group["maxReplicas"]
    for group, template, container in _containers(spec):
        gpus = container["resources"]["limits"].get("nvidia.com/gpu")
        assert container["image"] == (IMAGE_CUDA if gpus else IMAGE), f"{where}/{group}: image"
        res = container["resources"]
        assert res["requests"]["cpu"] and res["limits"]["memory"], f"{where}/{group}: resources"
        mounts = {m["name"] for m in container.get("volumeMounts", [])}
        volumes = {v["name"] for v in template["spec"].get("volumes", [])}
        assert mounts <= volumes, f"{where}/{group}: mounts without a volume"
        names = [p["name"] for p in container.get("ports", [])]
        assert len(names) == len(set(names))
        assert all(re.fullmatch(r"[a-z0-9]([a-z0-9-]{0,13}[a-z0-9])?", n) for n in names)
    head = spec["headGroupSpec"]["template"]["spec"]["containers"][0]
    ports = {p["containerPort"] for p in head["ports"]}
    assert RAY_PORTS | {METRICS_PORT, GRPC_PORT} <= ports, f"{where}: head ports {ports}"
    assert head_labels, f"{where}: the head needs labels for the Service selector"


def _check_service(service: dict, spec: dict, where: str) -> None:
    head_tpl = spec["headGroupSpec"]["template"]
    labels = {**head_tpl["metadata"]["labels"], "ray.io/node-type": "head"}  # KubeRay adds it
    assert service["apiVersion"] == "v1"
    assert service["spec"]["selector"].items() <= labels.items(), f"{where}: selector"
    named = {p["name"]: p["containerPort"] for p in head_tpl["spec"]["containers"][0]["ports"]}
    exposed = {}
    for port in service["spec"]["ports"]:
        target = port.get("targetPort", port["port"])
        exposed[port["port"]] = named[target] if isinstance(target, str) else target
    assert exposed == {METRICS_PORT: METRICS_PORT, GRPC_PORT: GRPC_PORT}


def test_kuberay_raycluster():
    docs = _by_kind(DEPLOY / "kuberay" / "raycluster.yaml")
    cluster = docs["RayCluster"]
    assert (cluster["apiVersion"], cluster["kind"]) == ("ray.io/v1", "RayCluster")
    _check_cluster_spec(cluster["spec"], "RayCluster")
    _check_service(docs["Service"], cluster["spec"], "raycluster.yaml")
    claims = {v["persistentVolumeClaim"]["claimName"]
              for _, t, _ in _containers(cluster["spec"]) for v in t["spec"].get("volumes", [])
              if "persistentVolumeClaim" in v}
    assert claims <= {docs["PersistentVolumeClaim"]["metadata"]["name"]}


def _entrypoint(job: dict) -> list[str]:
    return shlex.split(job["spec"]["entrypoint"])


def _option(argv: list[str], name: str, many: bool = False):
    values = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == name]
    return values if many else (values[-1] if values else None)


def test_kuberay_rayjob():
    docs = _by_kind(DEPLOY / "kuberay" / "rayjob.yaml")
    job = docs["RayJob"]
    assert (job["apiVersion"], job["kind"]) == ("ray.io/v1", "RayJob")
    assert job["spec"]["entrypoint"].startswith("sagmcs train --address auto")
    argv = _entrypoint(job)
    assert _option(argv, "--preset") in PRESETS
    assert int(_option(argv, "--metrics-port")) == METRICS_PORT
    assert int(_option(argv, "--grpc-port")) == GRPC_PORT
    # The --set overrides are real config fields, and they expose the endpoints to the Service.
    cfg = load_config(_option(argv, "--preset"), _option(argv, "--set", many=True))
    assert cfg.services.bind_host == "0.0.0.0"
    # … so the API needs a bearer token: the driver on the head reads $SAGMCS_TOKEN from a secret
    head_env = {e["name"]: e for e in
                job["spec"]["rayClusterSpec"]["headGroupSpec"]["template"]["spec"]["containers"][0]["env"]}
    assert "secretKeyRef" in head_env["SAGMCS_TOKEN"]["valueFrom"]

    spec = job["spec"]["rayClusterSpec"]
    _check_cluster_spec(spec, "RayJob")
    _check_service(docs["Service"], spec, "rayjob.yaml")
    run_dir = _option(argv, "--run-dir")
    head = spec["headGroupSpec"]["template"]["spec"]["containers"][0]
    assert any(run_dir.startswith(m["mountPath"].rstrip("/") + "/") for m in head["volumeMounts"]), \
        "the run directory is on a mounted volume"
    for container in job["spec"].get("submitterPodTemplate", {}).get("spec", {}).get("containers", []):
        assert container["image"] == IMAGE


def test_rayjob_cluster_is_the_raycluster():
    """The RayJob's cluster is the RayCluster's, but for the label that tells their Services
    apart."""
    cluster = _by_kind(DEPLOY / "kuberay" / "raycluster.yaml")["RayCluster"]["spec"]
    job = _by_kind(DEPLOY / "kuberay" / "rayjob.yaml")["RayJob"]["spec"]["rayClusterSpec"]

    def without_instance(spec):
        spec = copy.deepcopy(spec)
        for group in [spec["headGroupSpec"], *spec["workerGroupSpecs"]]:
            group["template"]["metadata"]["labels"].pop("app.kubernetes.io/instance", None)
        return spec

    assert without_instance(job) == without_instance(cluster)
    label = "app.kubernetes.io/instance"
    assert (cluster["headGroupSpec"]["template"]["metadata"]["labels"][label]
            != job["headGroupSpec"]["template"]["metadata"]["labels"][label])


# ------------------------------------------------------------------------------ Prometheus

def test_prometheus_scrapes_the_metrics_port():
    cfg = _yaml_docs(DEPLOY / "prometheus" / "prometheus.yml")[0]
    jobs = {job["job_name"]: job for job in cfg["scrape_configs"]}
    job = jobs["sagmcs"]
    assert job.get("scrape_interval", cfg["global"]["scrape_interval"]) == "5s"
    assert job.get("metrics_path", "/metrics") == "/metrics"
    targets = [t for sc in job["static_configs"] for t in sc["targets"]]
    assert targets == [f"127.0.0.1:{METRICS_PORT}"]
    readme = (DEPLOY / "prometheus" / "README.md").read_text(encoding="utf-8")
    assert "prometheus --config.file deploy/prometheus/prometheus.yml" in readme


@pytest.fixture
def promtool(require_tool) -> str:
    """The promtool executable; skip without it, fail under CI (tests/conftest.py)."""
    return require_tool("promtool", "Debian: apt-get install prometheus")


def test_promtool_check_config(promtool):
    out = subprocess.run([promtool, "check", "config", str(DEPLOY / "prometheus" / "prometheus.yml")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


# ------------------------------------------------------------------------------ Grafana

def _dashboard() -> dict:
    return json.loads((DEPLOY / "grafana" / "sagmcs-dashboard.json").read_text(encoding="utf-8"))


def _panels(dash: dict) -> list[dict]:
    out = []
    for panel in dash["panels"]:
        out.append(panel)
        out.extend(panel.get("panels", []))  # a collapsed row holds its panels
    return out


def _expressions(dash: dict) -> list[str]:
    """Every PromQL expression of the panels."""
    return [t["expr"] for p in _panels(dash) for t in p.get("targets", []) if t.get("expr")]


def _variable_queries(dash: dict) -> list[str]:
    out = []
    for var in dash["templating"]["list"]:
        if var["type"] == "query":
            query = var["query"]
            out.append(query["query"] if isinstance(query, dict) else query)
    return out


def _exposed_series() -> dict[str, str]:
    """Series name as scraped → family name in METRIC_FAMILIES (a counter's family may be keyed
    with or without its _total suffix)."""
    series = {}
    for name, kind in METRIC_FAMILIES.items():
        if kind == "gauge":
            series[name] = name
        elif kind == "counter":
            base = name[:-len("_total")] if name.endswith("_total") else name
            series.update({f"{base}_total": name, f"{base}_created": name})
        elif kind in ("histogram", "summary"):
            series.update({f"{name}_{s}": name for s in ("sum", "count", "created")})
            series[f"{name}_bucket" if kind == "histogram" else name] = name
        else:
            raise AssertionError(f"unknown metric type {kind} of {name}")
    return series


def test_exposed_series_match_the_real_exporter():
    """The name mapping the dashboard test relies on, checked against a scrape."""
    exporter = MetricsExporter()
    exporter.update_from_evaluation({k: {"mean": 1.0, "std": 0.0} for k in
                                     ("cfe", "coverage", "fairness", "energy", "reward")})
    exporter.update_from_training({"env_steps": 10, "episodes": 1, "updates": 2, "actor_restarts": 1,
                                   "loss": 0.5, "alpha": 0.1, "entropy": 1.0, "weights_version": 2,
                                   "replay_size": {"0": 5}, "policy_lag": [0, 1]})
    scraped = {line.split("{")[0].split(" ")[0]
               for line in exporter.render().decode().splitlines() if line and line[0] != "#"}
    expected = _exposed_series()
    assert scraped <= expected.keys()
    assert {s for s in expected if not s.endswith("_created")} <= scraped


def test_dashboard_structure():
    dash = _dashboard()
    assert dash["schemaVersion"] >= 36
    assert dash["uid"] and dash["title"]
    variables = {v["name"]: v for v in dash["templating"]["list"]}
    ds = [v for v in variables.values() if v["type"] == "datasource"]
    assert len(ds) == 1 and ds[0]["query"] == "prometheus"
    ref = "${%s}" % ds[0]["name"]
    panels = _panels(dash)
    ids = [p["id"] for p in panels]
    assert len(ids) == len(set(ids)), "panel ids are unique"
    for panel in panels:
        if panel["type"] == "row":
            continue
        assert panel["datasource"] == {"type": "prometheus", "uid": ref}, panel["title"]
        assert panel["targets"], panel["title"]
        for target in panel["targets"]:
            assert target.get("datasource", panel["datasource"]) == panel["datasource"]
        pos = panel["gridPos"]
        assert 0 <= pos["x"] and pos["x"] + pos["w"] <= 24 and pos["h"] > 0
    for var in variables.values():
        if var["type"] == "query":
            assert var["datasource"]["uid"] == ref
    # Every variable a query uses is defined.
    for text in _expressions(dash) + _variable_queries(dash):
        for used in re.findall(r"\$\{?(\w+)", text):
            assert used in variables or used.startswith("__"), f"undefined variable ${used}"


METRIC_NAME = re.compile(r"sagmcs_[a-z_]+")


def test_dashboard_metric_names_exist_in_the_exporter():
    dash = _dashboard()
    exposed = _exposed_series()
    used = {m for text in _expressions(dash) + _variable_queries(dash)
            for m in METRIC_NAME.findall(text)}
    unknown = used - exposed.keys()
    assert not unknown, f"the dashboard queries series the exporter does not expose: {unknown}"
    # Every family the exporter has is on the dashboard.
    families = {exposed[m] for m in used}
    assert set(METRIC_FAMILIES) <= families, f"not on the dashboard: {set(METRIC_FAMILIES) - families}"
    exprs = " ".join(_expressions(dash))
    assert re.search(r"rate\(sagmcs_env_steps_total(\{[^}]*\})?\[1m\]\)", exprs)
    assert re.search(r"rate\(sagmcs_learner_updates_total(\{[^}]*\})?\[1m\]\)", exprs)
    assert re.search(r"histogram_quantile\([^,]+,.*sagmcs_policy_lag_bucket", exprs)
    assert re.search(r"sum by \(le\)", exprs)
    titles = " ".join(p["title"].lower() for p in _panels(dash))
    for word in ("cfe", "coverage", "fairness", "energy", "reward", "loss", "α", "entropy",
                 "env steps/s", "updates/s", "replay", "policy lag"):
        assert word in titles, f"no panel titled {word}"


def test_dashboard_promql_parses(tmp_path, promtool):
    """Each panel expression, as a recording rule, through `promtool check rules` (PromQL's own
    parser), with the dashboard variables replaced by match-all regexes."""
    rules = []
    for i, expr in enumerate(_expressions(_dashboard())):
        expr = re.sub(r"\$\{?(job|instance)\}?", ".*", expr)
        rules.append({"record": f"sagmcs:dashboard:expr{i}", "expr": expr})
    path = tmp_path / "rules.yml"
    path.write_text(yaml.safe_dump({"groups": [{"name": "dashboard", "rules": rules}]}))
    out = subprocess.run([promtool, "check", "rules", str(path)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"{len(rules)} rules found" in out.stdout


def test_kuberay_has_a_gpu_group_for_the_learner():
    """A worker group with one GPU, for learning.device=auto to put the Ray learner on, in the
    CUDA build of the image that the Dockerfile documents."""
    for path in (DEPLOY / "kuberay" / "raycluster.yaml", DEPLOY / "kuberay" / "rayjob.yaml"):
        docs = _by_kind(path)
        spec = docs["RayCluster"]["spec"] if "RayCluster" in docs else \
            docs["RayJob"]["spec"]["rayClusterSpec"]
        gpu = [g for g in spec["workerGroupSpecs"] if g["groupName"] == "learner-gpu"]
        assert len(gpu) == 1, path
        assert gpu[0]["rayStartParams"]["num-gpus"] == "1"
        container = gpu[0]["template"]["spec"]["containers"][0]
        assert container["resources"]["limits"]["nvidia.com/gpu"] == 1
    text = (DEPLOY / "Dockerfile").read_text(encoding="utf-8")
    assert f"-t {IMAGE_CUDA}" in text and "TORCH_CUDA=1" in text
