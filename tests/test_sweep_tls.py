"""A sweep on a Dask cluster secured with TLS: a self-signed certificate made here, a `dask scheduler` and two
`dask worker` processes that require it, and the client given it through Dask's own configuration
(``distributed.comm.tls.*``, here as ``DASK_DISTRIBUTED__COMM__TLS__...`` environment variables; docs/sweep.md).
Without the certificate the sweep is refused in one line."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import dask_cluster

pytestmark = pytest.mark.fmu

PROJECT = Path(__file__).resolve().parents[1]
STUDY = """name = "tls"
scenario = "paper-tracking-2"
level = "kinematic"
stop_time = 0.5
[axes]
"kinematic.k1" = [0.5, 0.6, 0.7]
"""


def _certificate(folder: Path) -> tuple[Path, Path]:
    """(cert, key): a self-signed certificate for 127.0.0.1 (openssl), its own authority."""
    cert, key = folder / "cert.pem", folder / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out",
                    str(cert), "-days", "1", "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
                   check=True, capture_output=True)
    return cert, key


def _tls_env(cert: Path, key: Path) -> dict[str, str]:
    return {"DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION": "True",
            "DASK_DISTRIBUTED__COMM__TLS__CA_FILE": str(cert),
            "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT": str(cert),
            "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY": str(key)}


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    """(address, cert, key): a TLS scheduler and two workers on 127.0.0.1."""
    if subprocess.run(["which", "openssl"], capture_output=True).returncode != 0:
        pytest.skip("openssl is not installed")
    folder = tmp_path_factory.mktemp("dask_tls")
    cert, key = _certificate(folder)
    tls = ["--tls-ca-file", str(cert), "--tls-cert", str(cert), "--tls-key", str(key)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PROJECT), str(PROJECT / "components"),
                                                        os.environ.get("PYTHONPATH", "")]))
    from distributed.security import Security
    client = Security(tls_ca_file=str(cert), tls_client_cert=str(cert), tls_client_key=str(key),
                      require_encryption=True)
    with dask_cluster(folder, env, tls, ("--protocol", "tls"), client) as address:
        assert address.startswith("tls://"), address
        yield address, cert, key


def _sweep(tmp_path: Path, fmu_dir: Path, address: str, extra_env: dict[str, str]) -> subprocess.CompletedProcess:
    (tmp_path / "tls.toml").write_text(STUDY)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PROJECT), str(PROJECT / "components"),
                                                        os.environ.get("PYTHONPATH", "")]), **extra_env)
    return subprocess.run([sys.executable, "-m", "orchestration.cli", "--fmu-dir", str(fmu_dir), "sweep", "tls.toml",
                           "--scheduler", address, "--out", "out", "--no-plot", "--quiet"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)


def test_a_sweep_runs_on_a_tls_cluster_with_the_certificate_in_the_dask_configuration(tmp_path, ssmr_fmu_dir,
                                                                                   tls_cluster):
    address, cert, key = tls_cluster
    proc = _sweep(tmp_path, ssmr_fmu_dir, address, _tls_env(cert, key))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with open(tmp_path / "out" / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == ["ok"] * 3
    assert all(r["worker"].startswith("tls://127.0.0.1:") for r in rows)
    side = json.loads((tmp_path / "out" / "runs.json").read_text())
    assert side["cluster"]["scheduler"] == address and len(side["cluster"]["workers"]) == 2


def test_a_tls_cluster_without_the_certificate_is_refused_in_one_line(tmp_path, ssmr_fmu_dir, tls_cluster):
    address, _, _ = tls_cluster
    proc = _sweep(tmp_path, ssmr_fmu_dir, address, {})
    text = proc.stdout + proc.stderr
    assert proc.returncode == 2 and "Traceback" not in text, text
    line = [l for l in proc.stderr.splitlines() if l.startswith("error:")]
    assert len(line) == 1 and f"--scheduler {address}: cannot connect" in line[0] and "distributed.comm.tls" in line[0]
    runs = tmp_path / "out" / "runs.csv"      # the header alone, if anything: a rerun needs no --resume
    assert not runs.exists() or len(runs.read_text().splitlines()) <= 1
