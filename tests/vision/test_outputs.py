"""Tests of relgraph_vision.outputs and the folder rules of synth: nothing made is replaced or mixed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from relgraph_vision.cli import main
from relgraph_vision.datasets import VMRD, DatasetError
from relgraph_vision.datasets.synthetic import flat_scene, generate_synthetic
from relgraph_vision.datasets.writer import write_dataset
from relgraph_vision.outputs import (
    INCOMPLETE_MARKER,
    IncompleteFolderError,
    check_complete,
    refuse_existing,
    staged_folder,
)


def _tree(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (relative path -> bytes)."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _vmrd_copy(root: Path) -> Path:
    """A folder laid out like a real VMRD copy: image sets and one annotation, no synthetic.json."""
    (root / "ImageSets" / "Main").mkdir(parents=True)
    (root / "ImageSets" / "Main" / "trainval.txt").write_text("00001\n00002\n")
    (root / "ImageSets" / "Main" / "test.txt").write_text("00003\n")
    (root / "Annotations").mkdir()
    (root / "Annotations" / "00001.xml").write_text("<annotation/>")
    return root


def test_synth_refuses_a_real_vmrd_folder_even_with_force(tmp_path, capsys) -> None:
    """synth --out on a VMRD copy exits 2 naming the folder, with or without --force, and
    leaves every file as it was (the split lists were once rewritten)."""
    data = _vmrd_copy(tmp_path / "VMRD")
    before = _tree(data)
    for extra in ([], ["--force"]):
        argv = ["synth", "--out", str(data), "--n", "2", "--size", "64", "--no-progress"]
        assert main([*argv, *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(data) in err
    assert _tree(data) == before


def test_synth_over_a_dataset_needs_force_and_then_replaces_it_whole(tmp_path, capsys) -> None:
    """Without --force an existing synthetic dataset is refused; with it, the new dataset
    replaces the old one entirely: no old image is left beside the new split lists."""
    data = generate_synthetic(tmp_path / "d", 4, seed=0, size=64, progress=False)
    before = _tree(data)
    argv = ["synth", "--out", str(data), "--n", "2", "--size", "64", "--no-progress"]
    assert main(argv) == 2
    assert "--force" in capsys.readouterr().err
    assert _tree(data) == before
    assert main([*argv, "--force"]) == 0
    assert sorted(p.name for p in (data / "JPEGImages").iterdir()) == ["000000.jpg", "000001.jpg"]
    assert json.loads((data / "synthetic.json").read_text())["n"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # no staging folder left


def _interrupted(seed: int, index: int, size: tuple[int, int], image_id: str):
    """A scene maker that is interrupted (Ctrl-C) at the third scene."""
    if index == 2:
        raise KeyboardInterrupt
    return flat_scene(seed, index, size, image_id)


def test_interrupted_write_leaves_the_previous_dataset_usable(tmp_path) -> None:
    """Ctrl-C in the middle of replacing a dataset leaves the old one byte for byte, loadable,
    and no partial folder beside it."""
    data = generate_synthetic(tmp_path / "d", 3, seed=0, size=64, progress=False)
    before = _tree(data)
    with pytest.raises(KeyboardInterrupt):
        write_dataset(data, 5, _interrupted, seed=1, size=64, progress=False, replace=True)
    assert _tree(data) == before
    assert len(VMRD(data, split="trainval")) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_loader_refuses_a_folder_marked_incomplete(tmp_path) -> None:
    """A dataset whose writer was killed (its marker still there) is refused, naming the folder."""
    data = generate_synthetic(tmp_path / "d", 2, seed=0, size=64, progress=False)
    (data / INCOMPLETE_MARKER).write_text("being written\n")
    with pytest.raises(DatasetError, match=r"'.*d' is an incomplete dataset: .*interrupted"):
        VMRD(data)
    with pytest.raises(IncompleteFolderError):
        check_complete(data)


def test_staged_folder_writes_a_new_folder_and_refuses_a_full_one(tmp_path) -> None:
    """The staged folder holds the marker while written, becomes the target without it, and a
    non-empty target is refused unless replace is given."""
    target = tmp_path / "out"
    with staged_folder(target) as work:
        assert (work / INCOMPLETE_MARKER).is_file() and work.parent == tmp_path
        (work / "a.txt").write_text("a")
    assert _tree(target) == {"a.txt": b"a"}
    with pytest.raises(FileExistsError, match="not empty"), staged_folder(target):
        pass
    with staged_folder(target, replace=True) as work:
        (work / "b.txt").write_text("b")
    assert _tree(target) == {"b.txt": b"b"}


def test_refuse_existing_names_the_files_found(tmp_path) -> None:
    """refuse_existing lists what it found and ends with the hint."""
    (tmp_path / "model.pt").write_text("x")
    with pytest.raises(FileExistsError, match=r"already holds a run \(model.pt\); use --resume$"):
        refuse_existing(tmp_path, ["checkpoint.pt", "model.pt"], what="a run", hint="use --resume")


@pytest.mark.parametrize("jobs", ["0", "1000000000"])
def test_synth_jobs_bounded_before_work(tmp_path, capsys, jobs: str) -> None:
    """--jobs 0 or 10⁹ exits 2 with one line naming --jobs, and writes nothing."""
    argv = ["synth", "--out", str(tmp_path / "d"), "--n", "2", "--size", "64", "--jobs", jobs]
    assert main([*argv, "--no-progress"]) == 2
    assert capsys.readouterr().err.count("--jobs") == 1
    assert not (tmp_path / "d").exists()


def test_write_dataset_starts_no_more_workers_than_scenes(tmp_path, monkeypatch) -> None:
    """jobs larger than n starts at most n workers: one scene is written in this process, no
    pool at all (a pool of 10⁹ was once requested)."""
    import multiprocessing

    sizes = []
    real = multiprocessing.get_context

    class Spy:
        def __init__(self, ctx):
            self.ctx = ctx

        def Pool(self, processes, **kwargs):  # noqa: N802 (multiprocessing's name)
            sizes.append(processes)
            return self.ctx.Pool(processes, **kwargs)

    monkeypatch.setattr(multiprocessing, "get_context", lambda name: Spy(real(name)))
    write_dataset(tmp_path / "d", 1, flat_scene, size=64, jobs=4, progress=False)
    assert sizes == [] and len(list((tmp_path / "d" / "JPEGImages").iterdir())) == 1


def _frozen(path: Path, text: str = "precious") -> Path:
    """A write-protected file (mode 444) holding ``text``."""
    path.write_text(text)
    path.chmod(0o444)
    return path


@pytest.mark.parametrize(
    ("option", "name", "words"),
    [
        ("--out", "frozen.pt", "the file is not writable"),
        ("--out", "file.txt/m.pt", "is not a folder"),
        ("--json", "frozen.pt", "the file is not writable"),
        ("--diagram", "file.txt/r.png", "is not a folder"),
    ],
)
def test_calibrate_checks_every_output_before_the_fit(tmp_path, capsys, option, name, words):
    """calibrate refuses a write-protected or impossible --out/--json/--diagram before the
    dataset or model is read (the model file was once replaced, its mode lost), naming the
    option and the file, never an internal temporary name."""
    frozen = _frozen(tmp_path / "frozen.pt")
    (tmp_path / "file.txt").write_text("x")
    outputs = {"--out": str(tmp_path / "m.pt"), option: str(tmp_path / name)}
    argv = ["calibrate", "--data", str(tmp_path / "no-such-data"), "--split", "test"]
    assert main([*argv, *(x for pair in outputs.items() for x in pair)]) == 2
    err = capsys.readouterr().err
    assert f"{option} {tmp_path / name}: " in err and words in err and ".tmp" not in err
    assert frozen.read_text() == "precious" and (frozen.stat().st_mode & 0o777) == 0o444


def test_calibrate_bins_bounded_before_the_fit(tmp_path, capsys):
    """--bins 10¹² is refused at once (it once ran the whole fit, then MemoryError, exit 70)."""
    argv = ["calibrate", "--data", str(tmp_path), "--split", "test", "--out", "m.pt"]
    assert main([*argv, "--bins", str(10**12)]) == 2
    assert "--bins 1000000000000: must be 1 to" in capsys.readouterr().err


def test_task_json_checked_before_the_episodes(tmp_path, capsys):
    """task --json onto a write-protected file exits 2 before any episode runs; the file and
    its mode are kept."""
    frozen = _frozen(tmp_path / "results.json")
    argv = ["task", "--world", "flat", "--policy", "oracle", "--episodes", "1", "--size", "64"]
    assert main([*argv, "--no-progress", "--json", str(frozen)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""  # no table: nothing ran
    assert f"--json {frozen}: the file is not writable" in captured.err
    assert frozen.read_text() == "precious"


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_task_json_full_disk_names_the_option_and_the_file(capsys):
    """task --json /dev/full: one line naming --json and /dev/full (it once said only
    '[Errno 28] No space left on device')."""
    argv = ["task", "--world", "flat", "--policy", "oracle", "--episodes", "1", "--size", "64"]
    assert main([*argv, "--no-progress", "--json", "/dev/full"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--json /dev/full: cannot write: No space left" in err


def test_demo_output_folder_rules(tmp_path, capsys):
    """demo: an empty --out is refused (it once wrote into the current folder); a write-
    protected episode.gif is refused before the episode; an earlier demo's pictures are
    replaced only with --force."""
    argv = ["demo", "--world", "flat", "--policy", "oracle"]
    assert main([*argv, "--out", ""]) == 2
    assert "--out: empty path" in capsys.readouterr().err
    locked = tmp_path / "locked"
    locked.mkdir()
    _frozen(locked / "episode.gif")
    assert main([*argv, "--out", str(locked)]) == 2
    assert f"--out {locked / 'episode.gif'}: the file is not writable" in capsys.readouterr().err
    assert sorted(p.name for p in locked.iterdir()) == ["episode.gif"]
    out = tmp_path / "demo"
    out.mkdir()
    (out / "episode.png").write_bytes(b"an earlier demo")
    assert main([*argv, "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "episode.png").read_bytes() == b"an earlier demo"
    assert main([*argv, "--out", str(out), "--force"]) == 0
    assert (out / "episode.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize("command", ["synth", "train", "ablation"])
def test_folder_options_refuse_empty_a_file_and_under_a_file(command, tmp_path, capsys):
    """--out "" (once: train wrote its run into the current folder), a file, or a path under a
    file: exit 2, one line naming --out, before any work."""
    (tmp_path / "file").write_text("x")
    for out, words in (
        ("", "--out: empty path"),
        (str(tmp_path / "file"), "exists and is not a folder"),
        (str(tmp_path / "file" / "sub"), "is not a folder"),
    ):
        extra = ["--n", "2"] if command == "synth" else ["--data", str(tmp_path)]
        assert main([command, "--out", out, *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err and "--out" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]
