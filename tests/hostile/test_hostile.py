"""A hostile user's inputs, built here, small and fast: each must end in one line naming the path and
what is wrong, exit 1, and leave the output or run path as it was."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli.main import app
from mtcm_viz.checkpoint import file_sha256
from tests.conftest import cli_predict, cli_train

runner = CliRunner()


@pytest.fixture(scope="module")
def run(synth_data, tmp_path_factory):
    root = tmp_path_factory.mktemp("hostile")
    cache, out = root / "cache", root / "run"
    cli_train(synth_data, out, cache, epochs=1)
    return out, cache


def _snapshot(folder: Path) -> dict[str, str]:
    return {p.name: file_sha256(p) for p in sorted(folder.iterdir()) if p.is_file()}


def _one_line_error(res, *needles: str) -> None:
    assert res.exit_code == 1, res.output
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in res.output, err
    for n in needles:
        assert n in err, err


def _copy_run(run: Path, to: Path) -> Path:
    to.mkdir()
    for p in run.iterdir():
        (to / p.name).write_bytes(p.read_bytes())
    return to


def _predict(ck: Path, synth_data: Path, cache: Path, save: Path, *extra: str):
    args = ["predict", "--checkpoint", str(ck), "--data", str(synth_data), "--save", str(save)]
    return runner.invoke(app, [*args, "--cache-dir", str(cache), *extra])


# --- 3. silent data loss ------------------------------------------------------------------------


def test_train_refuses_to_overwrite_a_run_without_resume_or_overwrite(run, synth_data, tmp_path):
    out, cache = run
    before = _snapshot(out)
    args = ["train", str(synth_data), "--out", str(out), "--image-encoder", "tiny", "--epochs", "1"]
    res = runner.invoke(app, [*args, "--cache-dir", str(cache)])
    _one_line_error(res, str(out), "--resume", "--overwrite")
    assert _snapshot(out) == before
    other = tmp_path / "someone"
    other.mkdir()
    (other / "config.json").write_text('{"mine": true}')
    res = runner.invoke(app, [*args[:3], str(other), *args[4:], "--cache-dir", str(cache)])
    _one_line_error(res, "already holds config.json")
    assert (other / "config.json").read_text() == '{"mine": true}'
    res = runner.invoke(app, [*args[:3], str(tmp_path / "empty"), *args[4:], "--resume", "--cache-dir", str(cache)])
    _one_line_error(res, "no checkpoint to resume")
    copy = _copy_run(out, tmp_path / "copy")
    cli_train(synth_data, copy, cache, "--overwrite", epochs=1)  # asked for: replaced
    assert json.loads((copy / "config.json").read_text())["info"]["epoch"] == 1


def test_a_torn_run_folder_refuses_to_load(run, synth_data, tmp_path):
    out, cache = run
    torn = _copy_run(out, tmp_path / "torn")
    cli_train(synth_data, tmp_path / "other", cache, "--seed", "5", epochs=1)
    (torn / "model.safetensors").write_bytes((tmp_path / "other" / "model.safetensors").read_bytes())
    res = _predict(torn, synth_data, cache, tmp_path / "x.rrd")
    _one_line_error(res, "model.safetensors: does not match config.json")
    assert not (tmp_path / "x.rrd").exists()


# --- 1. small files that cost gigabytes -----------------------------------------------------------


def test_a_config_claiming_a_huge_model_is_refused_before_allocating(run, synth_data, tmp_path):
    out, cache = run
    for field, value in (("lstm_hidden", 1_000_000_000), ("n_sources", 10**9), ("lstm_hidden", 15000)):
        bad = _copy_run(out, tmp_path / f"{field}-{value}")
        meta = json.loads((bad / "config.json").read_text())
        meta["model_config"][field] = value
        (bad / "config.json").write_text(json.dumps(meta))
        res = _predict(bad, synth_data, cache, tmp_path / "x.rrd")
        _one_line_error(res, str(bad))  # the header check, or the config's own overflow, before any allocation
        assert any(
            m in res.stderr for m in ("do not fit the config", "does not describe a model", "must be an integer in")
        )


def test_a_sparse_4gb_model_file_is_not_read_whole(run, synth_data, tmp_path):
    out, cache = run
    bad = _copy_run(out, tmp_path / "sparse")
    with open(bad / "model.safetensors", "wb") as f:
        f.truncate(4 << 30)  # sparse: no disk, and reading it whole would take 4 GiB
    res = _predict(bad, synth_data, cache, tmp_path / "x.rrd")
    _one_line_error(res, "not a valid safetensors file")


# --- 4. silent nonsense ---------------------------------------------------------------------------


def test_nan_weights_are_refused(run, synth_data, tmp_path):
    from safetensors.torch import load_file, save_file

    out, cache = run
    bad = _copy_run(out, tmp_path / "nan")
    state = {
        k: v.float().fill_(float("nan")) if v.is_floating_point() else v
        for k, v in load_file(out / "model.safetensors").items()
    }
    save_file(state, str(bad / "model.safetensors"))
    meta = json.loads((bad / "config.json").read_text())
    meta["files"]["model.safetensors"] = file_sha256(bad / "model.safetensors")  # a consistent folder
    (bad / "config.json").write_text(json.dumps(meta))
    res = _predict(bad, synth_data, cache, tmp_path / "x.rrd")
    _one_line_error(res, "NaN or infinite")
    assert not (tmp_path / "x.rrd").exists()


def _rewrite_samples(src: Path, dst: Path, mode: str) -> None:
    import sys

    cmd = [sys.executable, "-m", "tests.hostile.rewrite", str(src), str(dst), mode]
    subprocess.run(cmd, check=True, cwd=Path(__file__).parents[2], capture_output=True)


def test_recordings_with_unknown_categories_wrong_types_or_other_instructions(run, synth_data, tmp_path):
    out, cache = run
    good = tmp_path / "good.rrd"
    cli_predict(out, synth_data, good, cache)
    unknown = tmp_path / "unknown.rrd"
    _rewrite_samples(good, unknown, "unknown-category")
    _one_line_error(runner.invoke(app, ["triage", str(unknown)]), str(unknown), "unknown category 'bogus'")
    typed = tmp_path / "typed.rrd"
    _rewrite_samples(good, typed, "int-instruction")
    _one_line_error(runner.invoke(app, ["triage", str(typed)]), str(typed), "field instruction is int")
    other = tmp_path / "other.rrd"  # the same data hash, but not the same instructions
    _rewrite_samples(good, other, "other-instructions")
    _one_line_error(runner.invoke(app, ["compare", str(good), str(other)]), "differ at sample")


# --- 5. leftovers and names -----------------------------------------------------------------------


def test_stale_partials_of_dead_writers_are_removed_and_said(run, synth_data, tmp_path, caplog):
    out, cache = run
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".run.rrd.{dead.pid}.partial"
    stale.write_bytes(b"half a recording")
    mine = tmp_path / f".run.rrd.{os.getppid()}.partial"  # a live process's: kept
    mine.write_bytes(b"busy")
    res = _predict(out, synth_data, cache, tmp_path / "run.rrd")
    assert res.exit_code == 0, res.output
    assert not stale.exists() and mine.exists() and (tmp_path / "run.rrd").is_file()
    assert f"removed {stale}, left by process {dead.pid}" in caplog.text  # a warning: stderr outside pytest


def test_a_long_output_name_is_written(run, synth_data, tmp_path):
    out, cache = run
    name = "r" * 236 + ".rrd"  # 240 characters: the name limit is 255, a temporary name must fit too
    res = _predict(out, synth_data, cache, tmp_path / name)
    assert res.exit_code == 0, res.output
    assert (tmp_path / name).is_file() and [p.name for p in tmp_path.iterdir()] == [name]


def test_unreadable_checkpoint_files_give_one_line(run, synth_data, tmp_path):
    """Root reads everything: run the CLI without CAP_DAC_OVERRIDE / CAP_DAC_READ_SEARCH (setpriv)."""
    import shutil
    import sys

    out, cache = run
    for name in ("config.json", "model.safetensors"):
        bad = _copy_run(out, tmp_path / f"locked-{name}")
        (bad / name).chmod(0)
        cmd = [sys.executable, "-c", "from cli.main import main; main()", "predict", "--checkpoint", str(bad)]
        cmd += ["--data", str(synth_data), "--save", str(tmp_path / "x.rrd"), "--cache-dir", str(cache)]
        if os.geteuid() == 0:
            if not shutil.which("setpriv"):
                pytest.skip("root without setpriv: cannot drop the capability to read every file")
            cmd = ["setpriv", "--bounding-set=-dac_override,-dac_read_search", *cmd]
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=Path(__file__).parents[2], timeout=300)
        assert res.returncode == 1, res.stderr
        err = res.stderr.strip()
        assert len(err.splitlines()) == 1 and str(bad / name) in err and "ermission denied" in err, err
        assert not (tmp_path / "x.rrd").exists()


# --- 6. exposure ----------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int) -> set[str]:
    """Local addresses listening on ``port`` (from /proc/net/tcp{,6})."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        if not os.path.exists(table):
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if state == "0A" and int(p, 16) == port:
                found.add(addr)
    return found


def test_the_served_web_viewer_listens_on_localhost_only(run, synth_data, tmp_path):
    from mtcm_viz.viz.stream import serve_command

    out, cache = run
    rrd = tmp_path / "run.rrd"
    cli_predict(out, synth_data, rrd, cache)
    web, grpc = _free_port(), _free_port()
    proc = subprocess.Popen(  # its own session: the viewer's launcher starts the real binary as a child
        serve_command(rrd, web_port=web, grpc_port=grpc),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (_listening(web) and _listening(grpc)):
            time.sleep(0.2)
        assert _listening(web) == {"0100007F"} and _listening(grpc) == {"0100007F"}  # 127.0.0.1, nothing else
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


# --- 1 (continued): inputs that would make the encoders allocate gigabytes -----------------------


def test_a_50mb_instruction_is_truncated_with_one_warning(tmp_path, caplog):
    from mtcm_viz.data import load_split
    from mtcm_viz.data.pfnpic import MAX_INSTRUCTION_CHARS
    from tests.conftest import obj, write_image, write_split

    root = tmp_path / "big"
    write_image(root / "image_file" / "1.png")
    huge = "bring the red can " * 3_000_000  # 54 MB
    write_split(root, [{"image_file": "1.png", "objects": [obj(2, 2, 10, 10, huge), obj(30, 20, 8, 8, "a cup")]}])
    ds = load_split(root, "validation")
    assert len(ds.samples[0].instruction) == MAX_INSTRUCTION_CHARS and ds.truncated == 1
    assert "1 instruction(s) longer than 2000 characters truncated" in caplog.text
    res = runner.invoke(app, ["dataset", "stats", str(root), "--json", str(tmp_path / "s.json")])
    assert res.exit_code == 0 and "truncated 1 over-long instruction(s)" in res.stderr
    assert json.loads((tmp_path / "s.json").read_text())["splits"][0]["truncated_instructions"] == 1


def test_a_nul_byte_in_image_file_is_one_line(tmp_path):
    from tests.conftest import obj, write_image, write_split

    root = tmp_path / "nul"
    write_image(root / "image_file" / "1.png")
    write_split(root, [{"image_file": "1.png\u0000x", "objects": [obj(2, 2, 10, 10, "the can")]}])
    res = runner.invoke(app, ["dataset", "stats", str(root)])
    _one_line_error(res, "validation.jsonl:1", "image_file: not a usable file name")


def test_thousands_of_objects_in_one_image_extract_in_bounded_batches(tmp_path):
    """2,000 candidates in one image: features come out right while at most one batch of crops exists."""
    import torch

    from mtcm_viz.data import load_split
    from mtcm_viz.features import cache
    from tests.conftest import obj, write_image, write_split

    root = tmp_path / "crowd"
    write_image(root / "image_file" / "1.png", size=(400, 300))
    objects = [obj(1 + (k % 50) * 7.5, 1 + (k // 50) * 7, 6, 6, f"object {k}") for k in range(2000)]
    write_split(root, [{"image_file": "1.png", "objects": objects}])
    ds = load_split(root, "validation")
    seen = []
    real = cache.crops_of
    cache.crops_of = lambda image, boxes, size: seen.append(len(boxes)) or real(image, boxes, size)
    try:
        img, _, off, _ = cache.extract_images(ds, "tiny", batch_size=64)
    finally:
        cache.crops_of = real
    assert img.shape[0] == 2000 and int(off[-1]) == 2000 and max(seen) <= 64
    assert torch.isfinite(img).all()


def test_an_interrupted_train_says_what_is_on_disk(run, synth_data, tmp_path):
    """SIGTERM during the second epoch: the message names the complete checkpoint the first one left."""
    import sys

    out, cache = run
    target = tmp_path / "interrupted"
    cmd = [sys.executable, "-c", "from cli.main import main; main()", "train", str(synth_data), "--out", str(target)]
    cmd += ["--image-encoder", "tiny", "--epochs", "200", "--cache-dir", str(cache)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, cwd=Path(__file__).parents[2])
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and not (target / "config.json").exists():
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=120)[1]
    assert proc.returncode == 130, err
    epoch = json.loads((target / "config.json").read_text())["info"]["epoch"]
    assert f"interrupted: {target} holds the complete checkpoint of epoch {epoch}" in " ".join(err.split())


# --- 7. outputs never replace what is not theirs ------------------------------------------------------


def test_an_output_that_is_an_input_or_another_output_is_refused(run, synth_data, tmp_path):
    out, cache = run
    rec = tmp_path / "a.rrd"
    cli_predict(out, synth_data, rec, cache)
    before = file_sha256(rec)
    for args, needle in (
        (["triage", str(rec), "--json", str(rec)], "is an input"),
        (["triage", str(rec), "--sheet", str(rec)], "is an input"),
        (["compare", str(rec), str(rec), "--json", str(rec)], "is an input"),
        (["triage", str(rec), "--json", str(tmp_path / "o"), "--csv", str(tmp_path / "o")], "name the same file"),
    ):
        _one_line_error(runner.invoke(app, args), needle)
    assert file_sha256(rec) == before and not (tmp_path / "o").exists()
    ck = _snapshot(out)
    res = _predict(out, synth_data, cache, out / "model.safetensors")
    _one_line_error(res, "is an input")
    assert _snapshot(out) == ck


def test_a_fifo_or_a_symlink_output_is_written_through_not_replaced(run, synth_data, tmp_path):
    import stat
    import threading

    out, cache = run
    rec = tmp_path / "a.rrd"
    cli_predict(out, synth_data, rec, cache)
    fifo = tmp_path / "report.fifo"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()))
    reader.start()
    res = runner.invoke(app, ["triage", str(rec), "--json", str(fifo)])
    reader.join(timeout=60)
    assert res.exit_code == 0, res.output
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and json.loads(got[0])["samples"] > 0  # still a FIFO, data went through
    target, link = tmp_path / "real.json", tmp_path / "link.json"
    target.write_text("old")
    link.symlink_to(target)
    assert runner.invoke(app, ["triage", str(rec), "--json", str(link)]).exit_code == 0
    assert link.is_symlink() and json.loads(target.read_text())["samples"] > 0


# --- 8. fields forged in recordings and checkpoints -------------------------------------------------


@pytest.mark.parametrize(
    ("mode", "needle", "args"),
    [
        ("target-999", "out of range", []),
        ("bad-likelihoods", "likelihoods is not comma-separated", []),
        ("nan-likelihoods", "likelihoods: every value", ["--threshold", "0.3"]),
        ("short-sources", "candidate_sources", ["--suspects", "3"]),
        ("garbage-reader", "source_reader", []),
        ("twice", "logged twice", []),
    ],
)
def test_forged_recording_fields_give_one_line(run, synth_data, tmp_path, mode, needle, args):
    out, cache = run
    good, bad = tmp_path / "good.rrd", tmp_path / f"{mode}.rrd"
    cli_predict(out, synth_data, good, cache)
    _rewrite_samples(good, bad, mode)
    _one_line_error(runner.invoke(app, ["triage", str(bad), *args]), str(bad), needle)
    if mode == "twice":
        _one_line_error(runner.invoke(app, ["compare", str(good), str(bad)]), "logged twice")


def test_markup_and_escape_sequences_from_a_recording_reach_the_terminal_inert(run, synth_data, tmp_path):
    out, cache = run
    good, bad = tmp_path / "good.rrd", tmp_path / "terminal.rrd"
    cli_predict(out, synth_data, good, cache)
    _rewrite_samples(good, bad, "terminal")
    from collections import Counter

    from mtcm_viz.viz.readback import read_run

    res = runner.invoke(app, ["triage", str(bad)])
    assert res.exit_code == 0, res.output
    assert "\x1b" not in res.stdout and "[/bold]" in res.stdout  # the tag printed as text, no escape sequence
    most = Counter(s["category"] for s in read_run(bad).samples).most_common(1)[0][0]
    res = runner.invoke(app, ["triage", str(bad), "--category", most])  # the instructions themselves
    assert res.exit_code == 0 and "\x1b" not in res.stdout and "[2J" in res.stdout


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda m: m.update(info=[]), "info.expected an object"),
        (lambda m: m["info"].update(epoch="abc"), "info.epoch"),
        (lambda m: m["info"].update(history="abc"), "info.history"),
        (lambda m: m["encoders"].update(max_tokens=100_000), "max_tokens"),
        (lambda m: m["calibration"].update(named_source_confidence="abc"), "named_source_confidence"),
        (lambda m: m["calibration"].update(source_accuracy="abc"), "source_accuracy"),
        (lambda m: m["model_config"].update(lstm_layers=10**6), "lstm_layers"),
    ],
)
def test_forged_checkpoint_fields_give_one_line(run, synth_data, tmp_path, edit, needle):
    out, cache = run
    ck = _copy_run(out, tmp_path / "ck")
    meta = json.loads((ck / "config.json").read_text())
    edit(meta)
    (ck / "config.json").write_text(json.dumps(meta))
    t0 = time.monotonic()
    _one_line_error(_predict(ck, synth_data, cache, tmp_path / "x.rrd"), needle)
    assert time.monotonic() - t0 < 60 and not (tmp_path / "x.rrd").exists()


def test_a_huge_mtcm_ctx_stack_is_refused_before_it_is_built():
    from mtcm_model import MTCMCtxConfig

    with pytest.raises(ValueError, match="n_layers must be an integer in"):
        MTCMCtxConfig(n_layers=10**6)


def test_mtcm_ctx_refuses_a_scene_with_more_candidates_than_it_attends_over(tmp_path):
    from mtcm_model import MTCMCtxConfig
    from mtcm_viz.data import load_split
    from mtcm_viz.errors import UserError
    from mtcm_viz.inference import check_scene_sizes
    from tests.conftest import obj, write_image, write_split

    most = MTCMCtxConfig.max_scene_candidates
    root = tmp_path / "d"
    write_image(root / "image_file" / "1.png", size=(2000, 2000))
    boxes = [obj(1 + (k % 60) * 30, 1 + (k // 60) * 30, 20, 20, "take it") for k in range(most + 1)]
    write_split(root, [{"image_file": "1.png", "objects": boxes}])
    with pytest.raises(UserError, match=f"has {most + 1:,} candidates"):
        check_scene_sizes(load_split(root, "validation"), MTCMCtxConfig())


def test_resume_on_other_data_or_beyond_its_epochs_is_refused(run, synth_data, tmp_path):
    out, cache = run
    ck = _copy_run(out, tmp_path / "ck")
    meta = json.loads((ck / "config.json").read_text())
    saved_hash, meta["info"]["train_hash"] = meta["info"]["train_hash"], "another data set"
    (ck / "config.json").write_text(json.dumps(meta))
    args = ["train", str(synth_data), "--out", str(ck), "--resume", "--image-encoder", "tiny", "--epochs", "3"]
    res = runner.invoke(app, [*args, "--cache-dir", str(cache)])
    _one_line_error(res, "other training data")
    # trained with another recipe than the preset now has (a preset changed since): the error names the field
    meta["info"]["train_hash"], meta["train_config"]["absent_copies"] = saved_hash, 0.5
    (ck / "config.json").write_text(json.dumps(meta))
    res = runner.invoke(app, [*args, "--cache-dir", str(cache)])
    _one_line_error(res, "absent_copies 0.5 in the checkpoint")


def test_two_trains_into_one_folder_do_not_both_write(tmp_path):
    from mtcm_viz.errors import UserError
    from mtcm_viz.io import FolderLock

    first = FolderLock(tmp_path / "run")
    with pytest.raises(UserError, match=f"pid {os.getpid()}"):
        FolderLock(tmp_path / "run")
    first.release()
    FolderLock(tmp_path / "run").release()  # released with its holder


def test_a_feature_cache_file_changed_in_place_is_recomputed(synth_data, tmp_path, caplog):
    from mtcm_viz.data import load_split
    from mtcm_viz.features.cache import cache_path, get_features
    from mtcm_viz.features.encoders import EncoderSpec

    ds = load_split(synth_data, "validation")
    spec = EncoderSpec(text_encoder="word", image_encoder="tiny")
    clean = get_features(ds, spec, cache_dir=tmp_path)
    path = cache_path(ds, spec, cache_dir=tmp_path, with_text=True)
    raw = bytearray(path.read_bytes())
    raw[-64:] = bytes(64)  # same size, other values
    path.write_bytes(bytes(raw))
    again = get_features(ds, spec, cache_dir=tmp_path)
    assert "checksum" in caplog.text and bool((again.img == clean.img).all())


def test_synth_is_bounded_and_never_writes_into_someone_elses_data(tmp_path):
    _one_line_error(runner.invoke(app, ["dataset", "synth", str(tmp_path / "d"), "--scenes", "10000000"]), "at most")
    assert not (tmp_path / "d").exists()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "en.train.jsonl").write_text("my data\n")
    _one_line_error(runner.invoke(app, ["dataset", "synth", str(mine)]), "not written by dataset synth")
    assert (mine / "en.train.jsonl").read_text() == "my data\n"


def test_connect_to_nothing_or_not_a_url_is_one_line_before_predicting(tmp_path):
    t0 = time.monotonic()
    _one_line_error(runner.invoke(app, ["predict", "--connect", "not a url"]), "expected a viewer URL")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed once the block ends: nobody listens there
    _one_line_error(
        runner.invoke(app, ["predict", "--connect", f"rerun+http://127.0.0.1:{port}/proxy"]), "no viewer answers"
    )
    assert time.monotonic() - t0 < 20
