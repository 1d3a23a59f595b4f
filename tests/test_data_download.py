"""The downloader against a local HTTP server serving DSSAT's files from LMAG_DSSAT_DATA."""

import functools
import http.server
import os
import threading

import pytest
from conftest import needs_data

from lmag_core import DSSATMaizeEnv
from lmag_core.dssat.data import DataDownloadError, download, manifest


@pytest.fixture
def server(tmp_path):
    root = os.environ["LMAG_DSSAT_DATA"]
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=root)
    handler.log_message = lambda *a, **k: None
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}/"
    httpd.shutdown()
    httpd.server_close()


@needs_data
def test_download_fills_the_cache_and_sites_run_from_it(server, tmp_path, monkeypatch):
    monkeypatch.setenv("LMAG_DATA_URL", server)
    monkeypatch.setenv("LMAG_CACHE", str(tmp_path / "cache"))
    folder = download(progress=None)
    assert all((folder / f).is_file() for f in manifest()["files"])
    monkeypatch.delenv("LMAG_DSSAT_DATA")
    env = DSSATMaizeEnv(site="zaragoza-1995")  # now found in the cache
    obs, _ = env.reset(seed=0)
    assert obs["sw"].shape == (7,)
    env.close()


@needs_data
def test_checksum_mismatch_is_refused_and_leaves_nothing(server, tmp_path, monkeypatch):
    served = tmp_path / "served"
    (served / "Maize").mkdir(parents=True)
    (served / "Maize" / "SIAZ9501.MZX").write_text("tampered")
    monkeypatch.setenv("LMAG_DATA_URL", served.as_uri())
    with pytest.raises(DataDownloadError, match=r"SIAZ9501\.MZX: checksum"):
        download(tmp_path / "cache", progress=None)
    assert not list((tmp_path / "cache").rglob("*.MZX*"))


def test_offline_download_fails_with_a_clear_message(tmp_path, monkeypatch):
    monkeypatch.setenv("LMAG_DATA_URL", "http://127.0.0.1:9/")  # discard port: nothing listens
    with pytest.raises(DataDownloadError, match="LMAG_DSSAT_DATA"):
        download(tmp_path / "cache", timeout_s=2, progress=None)
