"""The deployment files: docker-compose.yml validated by `docker-compose config`, and the files it mounts.

No Docker engine is needed: `docker-compose config` only parses, interpolates and validates.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
SECRETS = {
    "SILO_REDIS_PASSWORD": "test-redis-pw",
    "SILO_GRPC_TOKEN": "test-token",
    "RAY_AUTH_TOKEN": "test-ray-token",
    "GRAFANA_ADMIN_PASSWORD": "test-gf",
}


def _compose() -> str:
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip(
            "docker-compose is not installed (apt-get install docker-compose): cannot validate the compose file"
        )
    return exe


def _config(env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if k not in SECRETS}
    return subprocess.run(
        [_compose(), "-f", str(ROOT / "docker-compose.yml"), "config"],
        cwd=ROOT,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.fixture(scope="module")
def config() -> dict[str, Any]:
    done = _config(SECRETS)
    assert done.returncode == 0, done.stderr
    data: dict[str, Any] = yaml.safe_load(done.stdout)
    return data


def test_compose_config_is_valid_and_has_every_service(config: dict[str, Any]) -> None:
    assert set(config["services"]) == {"redis", "ray-head", "actors", "learner", "prometheus", "grafana"}


def test_compose_requires_the_secrets() -> None:
    done = _config({k: v for k, v in SECRETS.items() if k != "SILO_REDIS_PASSWORD"})
    assert done.returncode != 0
    assert "SILO_REDIS_PASSWORD" in done.stderr


def test_compose_requires_the_ray_token_and_gives_it_to_every_ray_container(config: dict[str, Any]) -> None:
    done = _config({k: v for k, v in SECRETS.items() if k != "RAY_AUTH_TOKEN"})
    assert done.returncode != 0
    assert "RAY_AUTH_TOKEN" in done.stderr
    for name in ("ray-head", "actors", "learner"):
        assert config["services"][name]["environment"]["RAY_AUTH_TOKEN"] == SECRETS["RAY_AUTH_TOKEN"], name


def test_images_and_build_are_overridable_from_the_environment() -> None:
    env = {
        **SECRETS,
        "SILO_BASE_IMAGE": "mirror/python:3.11",
        "SILO_TORCH_SPEC": "/wheels/torch.whl",
        "SILO_REDIS_IMAGE": "mirror/redis:7",
        "SILO_PROMETHEUS_IMAGE": "mirror/prometheus:2",
        "SILO_GRAFANA_IMAGE": "mirror/grafana:11",
    }
    done = _config(env)
    assert done.returncode == 0, done.stderr
    services = yaml.safe_load(done.stdout)["services"]
    assert services["learner"]["build"]["args"]["BASE_IMAGE"] == "mirror/python:3.11"
    assert services["learner"]["build"]["args"]["TORCH_SPEC"] == "/wheels/torch.whl"
    assert services["redis"]["image"] == "mirror/redis:7"
    assert services["prometheus"]["image"] == "mirror/prometheus:2"
    assert services["grafana"]["image"] == "mirror/grafana:11"
    defaults = yaml.safe_load(_config(SECRETS).stdout)["services"]
    assert defaults["redis"]["image"] == "redis:7.2"
    assert defaults["prometheus"]["image"].startswith("prom/prometheus:")
    assert defaults["learner"]["build"]["args"]["BASE_IMAGE"] == "python:3.11-slim-bookworm"


def test_dockerignore_keeps_the_build_context_to_the_sources() -> None:
    lines = [ln.strip() for ln in (ROOT / ".dockerignore").read_text().splitlines()]
    assert lines[lines.index("*")] == "*"  # everything out, then the sources back in
    for kept in ("!pyproject.toml", "!proto/", "!silo/", "!services/"):
        assert kept in lines


def test_redis_service_uses_the_repo_config_with_aof_and_password(config: dict[str, Any]) -> None:
    redis = config["services"]["redis"]
    mounts = [str(v) for v in redis["volumes"]]
    assert any("deploy/redis.conf" in m and m.endswith(":ro") for m in mounts)
    assert "--requirepass" in " ".join(redis["command"])
    assert "ports" not in redis  # only on the compose network
    conf = (ROOT / "deploy" / "redis.conf").read_text()
    assert "appendonly yes" in conf and "appendfsync always" in conf
    assert redis["environment"]["SILO_REDIS_PASSWORD"] == SECRETS["SILO_REDIS_PASSWORD"]


def test_silo_services_get_the_secrets_and_the_driver_command(config: dict[str, Any]) -> None:
    services = config["services"]
    for name in ("ray-head", "actors", "learner"):
        env = services[name]["environment"]
        assert env["SILO_REDIS_PASSWORD"] == SECRETS["SILO_REDIS_PASSWORD"], name
        assert env["SILO_GRPC_TOKEN"] == SECRETS["SILO_GRPC_TOKEN"], name
        assert services[name]["build"]["dockerfile"] == "deploy/Dockerfile"
    learner = " ".join(services["learner"]["command"])
    for flag in ("services.train", "--ray-address auto", "--redis-url redis://redis:6379/0", "--auto-resume"):
        assert flag in learner
    assert services["learner"]["depends_on"]["redis"]["condition"] == "service_healthy"
    published = [p for s in services.values() for p in s.get("ports", [])]
    assert published and all(str(p.get("host_ip", "")) == "127.0.0.1" for p in published if isinstance(p, dict))


def test_dockerfile_and_mounted_files_exist() -> None:
    docker = (ROOT / "deploy" / "Dockerfile").read_text()
    assert "gen_proto.py" in docker and "torch==2.13.0" in docker
    prom = yaml.safe_load((ROOT / "deploy" / "prometheus.yml").read_text())
    assert any("file_sd_configs" in job for job in prom["scrape_configs"])
    ds = yaml.safe_load((ROOT / "deploy/grafana/provisioning/datasources/prometheus.yml").read_text())
    assert ds["datasources"][0]["url"] == "http://prometheus:9090"
    provider = yaml.safe_load((ROOT / "deploy/grafana/provisioning/dashboards/silo.yml").read_text())
    assert provider["providers"][0]["options"]["path"] == "/var/lib/grafana/dashboards"
    dash = json.loads((ROOT / "deploy/grafana/dashboards/silo.json").read_text())
    exprs = [t["expr"] for p in dash["panels"] for t in p["targets"]]
    assert any("silo_actor_env_steps_total" in e for e in exprs)
    assert any("silo_learner_updates_per_s" in e for e in exprs)
    assert all(p["datasource"]["uid"] == ds["datasources"][0]["uid"] for p in dash["panels"])


def test_kuberay_manifest_parses() -> None:
    job = yaml.safe_load((ROOT / "deploy" / "kuberay" / "rayjob.yaml").read_text())
    assert job["kind"] == "RayJob"
    assert "services.train" in job["spec"]["entrypoint"] and "--ray-address auto" in job["spec"]["entrypoint"]


def test_kuberay_pods_all_get_the_secrets_with_the_ray_token() -> None:
    text = (ROOT / "deploy" / "kuberay" / "rayjob.yaml").read_text()
    assert "RAY_AUTH_TOKEN" in text  # created in the secret every pod reads
    spec = yaml.safe_load(text)["spec"]
    pods = [spec["rayClusterSpec"]["headGroupSpec"]["template"], spec["submitterPodTemplate"]]
    pods += [g["template"] for g in spec["rayClusterSpec"]["workerGroupSpecs"]]
    for pod in pods:
        for container in pod["spec"]["containers"]:
            assert {"secretRef": {"name": "silo-secrets"}} in container["envFrom"], container["name"]
