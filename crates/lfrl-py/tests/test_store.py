"""lfrl.upload / lfrl.download: privates trained by the binary uploaded from Python, a
generation made by `lfrl cloud evolve` read back byte for byte as `lfrl download` writes it,
clear errors for bad input."""

import json
import subprocess

import pytest

import lfrl


def run(lfrl_bin, *args):
    return subprocess.run([str(lfrl_bin), *map(str, args)], check=True, capture_output=True, text=True).stdout


def fails(lfrl_bin, *args):
    result = subprocess.run([str(lfrl_bin), *map(str, args)], capture_output=True, text=True)
    assert result.returncode != 0, result.stdout
    return result.stderr


@pytest.fixture(scope="module")
def privates(lfrl_bin, tmp_path_factory):
    """Two private models trained by the binary, and a shared one fused from them."""
    folder = tmp_path_factory.mktemp("privates")
    common = ["--steps", 2000, "--hidden", "32,16", "--eval-episodes", "0", "--quiet"]
    for name, arena, seed in [("a", "env1", 2), ("b", "env2", 5)]:
        run(lfrl_bin, "train", "--env", arena, "--seed", seed, "--out", folder / f"{name}.st",
            "--run-dir", folder / f"run-{name}", *common)
    run(lfrl_bin, "fuse", folder / "a.st", folder / "b.st", "--out", folder / "shared.st", "--samples", 2000,
        "--epochs", 5, "--quiet")
    return folder


def test_upload_evolve_download_matches_the_cli(lfrl_bin, privates, tmp_path):
    store = tmp_path / "store"  # made by the first upload
    first = lfrl.upload(privates / "a.st", store, robot="notebook")
    assert first["new"] and first["robot"] == "notebook"
    assert first["key"] == f"privates/{first['sha256']}.st" and len(first["sha256"]) == 64
    both = lfrl.upload([privates / "a.st", privates / "b.st"], str(store))
    assert [r["new"] for r in both] == [False, True], "uploads are idempotent"
    assert both[0]["sha256"] == first["sha256"] and both[0]["robot"] == "notebook"
    # The CLI sees what Python uploaded: the same keys, already there.
    cli = json.loads(run(lfrl_bin, "upload", privates / "a.st", privates / "b.st", "--store", store, "--json"))
    assert [(u["key"], u["new"]) for u in cli["uploads"]] == [(both[0]["key"], False), (both[1]["key"], False)]

    with pytest.raises(lfrl.StoreError, match="has no shared model yet; `lfrl cloud evolve --store"):
        lfrl.download(store, out=tmp_path / "none.st")
    run(lfrl_bin, "cloud", "evolve", "--store", store, "--recipe", "paper", "--samples", 2000, "--epochs", 5,
        "--admit-episodes", 0)

    got = lfrl.download(store, out=tmp_path / "py.st")
    assert got["generation"] == 1 and got["key"] == "shared/000001.st"
    assert got["out"] == tmp_path / "py.st"
    run(lfrl_bin, "download", "--store", store, "--out", tmp_path / "cli.st")
    assert (tmp_path / "py.st").read_bytes() == (tmp_path / "cli.st").read_bytes()
    assert (tmp_path / "py.st").read_bytes() == (store / "shared" / "000001.st").read_bytes()
    model = lfrl.load_model(tmp_path / "py.st", backend="numpy")
    assert model.meta["entries"]["kind"] == "shared" and model.meta["tensor_sha256"] == got["sha256"]

    # file:// and a generation number reach the same object; an existing file is kept.
    with pytest.raises(FileExistsError, match="overwrite=True"):
        lfrl.download(f"file://{store}", 1, tmp_path / "py.st")
    again = lfrl.download(f"file://{store}", 1, tmp_path / "py.st", overwrite=True)
    assert again["generation"] == 1 and (tmp_path / "py.st").read_bytes() == (tmp_path / "cli.st").read_bytes()
    assert not list(tmp_path.glob("*.tmp*")) and not [p for p in tmp_path.iterdir() if p.name.startswith(".")]

    # A generation the store does not hold: the CLI's message, in Python's words.
    with pytest.raises(lfrl.StoreError, match=r"has no generation 4: it has only 1G; the latest is 1 \(generation=None\)"):
        lfrl.download(store, 4, tmp_path / "four.st")
    assert not (tmp_path / "four.st").exists()
    assert "has no generation 4: it has only 1G" in fails(lfrl_bin, "download", "--store", store, "--generation", 4,
                                                           "--out", tmp_path / "four.st")


def test_download_without_out_writes_the_generation_in_the_current_folder(lfrl_bin, privates, tmp_path, monkeypatch):
    store = tmp_path / "store"
    lfrl.upload([privates / "a.st", privates / "b.st"], store)
    run(lfrl_bin, "cloud", "evolve", "--store", store, "--recipe", "paper", "--samples", 2000, "--epochs", 5,
        "--admit-episodes", 0)
    monkeypatch.chdir(tmp_path)
    got = lfrl.download(store)
    assert got["out"].name == "1G.st" and (tmp_path / "1G.st").read_bytes() == (store / "shared/000001.st").read_bytes()


def test_a_shared_model_is_refused_as_a_private(lfrl_bin, privates, tmp_path):
    store = tmp_path / "store"
    with pytest.raises(ValueError, match="it is a shared model \\(kind = shared\\); upload is for private models"):
        lfrl.upload(privates / "shared.st", store)
    # Nothing written, as the CLI: every file is checked before the store is made.
    with pytest.raises(ValueError, match="shared.st: it is a shared model"):
        lfrl.upload([privates / "a.st", privates / "shared.st"], store)
    assert not store.exists()
    assert "it is a shared model (kind = shared)" in fails(lfrl_bin, "upload", privates / "shared.st", "--store", store)


def test_a_truncated_file_is_refused(lfrl_bin, privates, tmp_path):
    cut = tmp_path / "cut.st"
    data = (privates / "a.st").read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    store = tmp_path / "store"
    with pytest.raises(ValueError, match="cannot upload .*cut.st: not a valid model file"):
        lfrl.upload(cut, store)
    assert not store.exists()
    cli = fails(lfrl_bin, "upload", cut, "--store", store)
    assert "not a valid model file" in cli
    with pytest.raises(OSError, match="cannot upload .*missing.st"):
        lfrl.upload(tmp_path / "missing.st", store)


def test_bad_stores_raise_clear_errors(privates, tmp_path):
    a_file = tmp_path / "plain.txt"
    a_file.write_text("not a store")
    with pytest.raises(lfrl.StoreError, match="is not an lfrl store"):
        lfrl.upload(privates / "a.st", a_file)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(lfrl.StoreError, match="is not an lfrl store"):
        lfrl.upload(privates / "a.st", other)
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    with pytest.raises(lfrl.StoreError, match="no store at"):
        lfrl.download(tmp_path / "nowhere", out=tmp_path / "x.st")
    with pytest.raises(ValueError, match="keeps nothing after this call returns"):
        lfrl.upload(privates / "a.st", "memory://")
    with pytest.raises(ValueError, match="unsupported store address"):
        lfrl.download("gs://bucket/x", out=tmp_path / "x.st")
    with pytest.raises(ValueError, match="generation is a number from 1"):
        lfrl.download(tmp_path, 0, tmp_path / "x.st")
    with pytest.raises(TypeError, match="generation is an int"):
        lfrl.download(tmp_path, "latest", tmp_path / "x.st")
    with pytest.raises(ValueError, match="robot: a robot name cannot be empty"):
        lfrl.upload(privates / "a.st", tmp_path / "s", robot="")
    with pytest.raises(OSError, match="folder .* does not exist"):
        lfrl.download(tmp_path, out=tmp_path / "no" / "x.st")
    assert not (tmp_path / "x.st").exists()


def test_s3_credentials_are_never_printed(privates, monkeypatch):
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "AKIDEXAMPLE")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "s3cr3t-do-not-print")
    monkeypatch.setenv("AWS_REGION", "us-east-1")
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9")  # nothing listens on the discard port
    monkeypatch.setenv("AWS_ALLOW_HTTP", "true")
    with pytest.raises(lfrl.StoreError) as error:
        lfrl.upload(privates / "a.st", "s3://bucket/prefix")
    assert "s3://bucket/prefix" in str(error.value)
    assert "s3cr3t" not in str(error.value) and "AKIDEXAMPLE" not in str(error.value)


@pytest.fixture
def moto_s3(monkeypatch):
    """A moto S3 server on 127.0.0.1 at a free port with a bucket `fleet`, and the AWS_*
    variables that reach it; the server is stopped afterwards."""
    import shutil
    import socket
    import time
    import urllib.request

    moto = shutil.which("moto_server")
    # Fail, not skip: .ci/run installs moto and puts its scripts folder on PATH.
    assert moto, 'moto_server is not on PATH: python3 -m pip install "moto[server]"'
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = subprocess.Popen([moto, "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        endpoint = f"http://127.0.0.1:{port}"
        for _ in range(600):
            try:
                urllib.request.urlopen(urllib.request.Request(f"{endpoint}/fleet", method="PUT"), timeout=1)
                break
            except OSError:
                assert server.poll() is None, "moto_server exited"
                time.sleep(0.1)
        else:
            raise AssertionError("moto_server did not answer within 60 s")
        for name, value in [("AWS_ACCESS_KEY_ID", "AKIALFRLTESTKEY00001"),
                            ("AWS_SECRET_ACCESS_KEY", "lfrl-test-secret-do-not-print"),
                            ("AWS_REGION", "us-east-1"), ("AWS_ENDPOINT_URL", endpoint), ("AWS_ALLOW_HTTP", "true")]:
            monkeypatch.setenv(name, value)
        yield "s3://fleet/lab"
    finally:
        server.terminate()
        server.wait(timeout=30)


def test_an_s3_store_goes_through_the_same_code(lfrl_bin, privates, moto_s3, tmp_path):
    uploads = lfrl.upload([privates / "a.st", privates / "b.st"], moto_s3, robot="tb3-s3")
    assert [u["new"] for u in uploads] == [True, True] and uploads[0]["store"] == moto_s3
    cli = json.loads(run(lfrl_bin, "upload", privates / "a.st", "--store", moto_s3, "--json"))
    assert cli["uploads"][0]["key"] == uploads[0]["key"] and not cli["uploads"][0]["new"]
    run(lfrl_bin, "cloud", "evolve", "--store", moto_s3, "--recipe", "paper", "--samples", 2000, "--epochs", 5,
        "--admit-episodes", 0)
    got = lfrl.download(moto_s3, out=tmp_path / "py.st")
    run(lfrl_bin, "download", "--store", moto_s3, "--out", tmp_path / "cli.st")
    assert got["generation"] == 1 and (tmp_path / "py.st").read_bytes() == (tmp_path / "cli.st").read_bytes()
    with pytest.raises(lfrl.StoreError) as error:
        lfrl.download(moto_s3, 2, tmp_path / "two.st")
    assert "has no generation 2" in str(error.value) and "do-not-print" not in str(error.value)
