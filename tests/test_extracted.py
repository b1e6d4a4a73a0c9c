"""ssp.extracted: archives extracted once per content into the user's cache."""

from __future__ import annotations

import os
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from ssp import extracted
from ssp.extracted import extracted_once
from ssp.package import safe_extract

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty user cache of this test's own; the cache switched on."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv(extracted.EXTRACTION_CACHE_ENV, raising=False)
    return tmp_path / "xdg" / "nnhfc" / "extracted"


def _archive(path, members):
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


class Counting:
    """safe_extract, counting its calls."""

    def __init__(self):
        self.calls = 0

    def __call__(self, archive, folder):
        self.calls += 1
        safe_extract(archive, folder)


def _entries(cache):
    return sorted(p.name for p in cache.iterdir() if p.name != ".index")


def test_one_folder_per_content_extracted_once(cache, tmp_path):
    a = _archive(tmp_path / "a.zip", {"x.txt": b"one", "d/y.bin": bytes(range(256)) * 10})
    b = tmp_path / "elsewhere" / "b.zip"
    b.parent.mkdir()
    b.write_bytes(a.read_bytes())
    ex = Counting()
    first = extracted_once(a, "test", ex)
    assert first.parent == cache.resolve() and (first / "x.txt").read_bytes() == b"one"
    assert (first / "d" / "y.bin").read_bytes() == bytes(range(256)) * 10
    assert extracted_once(a, "test", ex) == first and extracted_once(b, "test", ex) == first
    assert ex.calls == 1                           # the same bytes at another path: the same folder
    assert extracted_once(a, "other", ex) != first and ex.calls == 2     # another way of extracting
    c = _archive(tmp_path / "c.zip", {"x.txt": b"two"})
    assert (extracted_once(c, "test", ex) / "x.txt").read_bytes() == b"two" and ex.calls == 3
    listing = (first / ".complete").read_text().splitlines()
    assert listing == ["2560 d/y.bin", "3 x.txt"]


def test_a_rewritten_archive_is_hashed_again_and_an_unchanged_one_is_not(cache, tmp_path, monkeypatch):
    a = _archive(tmp_path / "a.zip", {"x.txt": b"one"})
    hashed = []
    real = extracted.archive_key
    monkeypatch.setattr(extracted, "archive_key", lambda path, what: hashed.append(path) or real(path, what))
    first = extracted_once(a, "test", safe_extract)
    assert extracted_once(a, "test", safe_extract) == first and len(hashed) == 1    # the index's key
    time.sleep(0.01)
    _archive(a, {"x.txt": b"two"})                 # the same path, other bytes
    second = extracted_once(a, "test", safe_extract)
    assert len(hashed) == 2 and second != first and (second / "x.txt").read_bytes() == b"two"
    assert real(a, "test") == second.name         # the key is the content's


def test_a_failed_or_interrupted_extraction_keeps_nothing_and_fails_again(cache, tmp_path):
    a = _archive(tmp_path / "a.zip", {"x.txt": b"one"})

    def failing(archive, folder):
        safe_extract(archive, folder)
        raise KeyboardInterrupt

    for _ in range(2):
        with pytest.raises(KeyboardInterrupt):
            extracted_once(a, "test", failing)
        assert _entries(cache) == []               # no .partial-* folder, no entry
    bad = tmp_path / "bad.zip"
    with zipfile.ZipFile(bad, "w") as z:
        z.writestr("../evil.txt", b"x")
    for _ in range(2):                             # refused each time, as without the cache
        with pytest.raises(ValueError, match="leaves the folder"):
            extracted_once(bad, "test", safe_extract)
    assert _entries(cache) == [] and not (tmp_path / "evil.txt").exists()


@pytest.mark.parametrize("damage", ["removed", "cut short", "listing removed"])
def test_a_folder_damaged_behind_the_cache_is_extracted_again(cache, tmp_path, damage):
    a = _archive(tmp_path / "a.zip", {"x.txt": b"one", "y.txt": b"second file"})
    ex = Counting()
    folder = extracted_once(a, "test", ex)
    if damage == "removed":
        (folder / "y.txt").unlink()
    elif damage == "cut short":
        (folder / "y.txt").write_bytes(b"sec")
    else:
        (folder / ".complete").unlink()
    assert extracted_once(a, "test", ex) == folder and ex.calls == 2
    assert (folder / "y.txt").read_bytes() == b"second file"


def test_another_process_finishing_first_gives_both_its_folder(cache, tmp_path):
    """Two extractions of one archive at once: the one that renames second finds the first's
    complete folder there and takes it (simulated: the other process finishes inside this
    one's extraction)."""
    a = _archive(tmp_path / "a.zip", {"x.txt": b"one"})
    theirs = []

    def racing(archive, folder):
        safe_extract(archive, folder)
        theirs.append(extracted_once(archive, "test", safe_extract))    # the other process

    mine = extracted_once(a, "test", racing)
    assert mine == theirs[0] and (mine / "x.txt").read_bytes() == b"one"
    assert _entries(cache) == [mine.name]          # our partial folder is gone


def test_two_processes_extracting_at_once_share_one_folder(cache, tmp_path):
    a = _archive(tmp_path / "a.zip", {f"m{i}.bin": os.urandom(1 << 16) for i in range(64)})
    code = ("import sys; from ssp.extracted import extracted_once; from ssp.package import safe_extract; "
            "print(extracted_once(sys.argv[1], 'test', safe_extract))")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([sys.executable, "-c", code, str(a)], stdout=subprocess.PIPE, text=True, env=env)
             for _ in range(4)]
    folders = {p.communicate(timeout=120)[0].strip() for p in procs}
    assert all(p.returncode == 0 for p in procs)
    assert len(folders) == 1 and _entries(cache) == [Path(folders.pop()).name]


def test_switched_off_too_big_or_unreadable_gives_none(cache, tmp_path, monkeypatch):
    a = _archive(tmp_path / "a.zip", {"x.txt": b"one"})
    monkeypatch.setenv(extracted.EXTRACTION_CACHE_ENV, "off")
    assert extracted_once(a, "test", safe_extract) is None
    monkeypatch.setenv(extracted.EXTRACTION_CACHE_ENV, "1")
    monkeypatch.setattr(extracted, "MAX_CACHED_BYTES", a.stat().st_size - 1)
    assert extracted_once(a, "test", safe_extract) is None
    assert extracted_once(tmp_path / "missing.zip", "test", safe_extract) is None
    assert not cache.exists() or _entries(cache) == []


def test_the_cache_keeps_the_folders_used_last_and_any_used_lately(cache, tmp_path, monkeypatch):
    monkeypatch.setattr(extracted, "KEEP", 3)
    folders = [extracted_once(_archive(tmp_path / f"{i}.zip", {"i.txt": str(i)}), "test", safe_extract)
               for i in range(5)]
    assert len(_entries(cache)) == 5               # all used in the last FRESH_S seconds
    old = time.time() - 2 * extracted.FRESH_S
    for i, f in enumerate(folders[:4]):            # 0..3 used long ago, 3 the most recently of them
        os.utime(f, (old + i, old + i))
    stale = cache / ".partial-stale"
    stale.mkdir()
    os.utime(stale, (time.time() - 7200, time.time() - 7200))     # an extraction killed 2 h ago
    extracted_once(_archive(tmp_path / "5.zip", {"i.txt": "5"}), "test", safe_extract)
    kept = _entries(cache)
    assert folders[4].name in kept and folders[3].name in kept and len(kept) == 3
    assert not any(f.name in kept for f in folders[:3]) and not stale.exists()


def test_a_cache_others_may_write_into_is_not_used(cache, tmp_path):
    """Its binaries are loaded: a folder of ours made under a permissive umask is made
    private first; one of another user is not used at all."""
    a = _archive(tmp_path / "a.zip", {"x.txt": b"one"})
    cache.mkdir(parents=True)
    cache.chmod(0o777)
    assert extracted_once(a, "test", safe_extract) is not None and cache.stat().st_mode & 0o777 == 0o700
    if not hasattr(os, "getuid") or os.getuid() != 0:
        pytest.skip("making a folder another user's needs root")
    os.chown(cache, 12345, 12345)
    assert extracted_once(a, "test", safe_extract) is None


def test_a_broken_folder_that_cannot_be_replaced_gives_none_and_keeps_nothing(cache, tmp_path, monkeypatch):
    """Where a damaged folder of the same key cannot be removed (on Windows, a binary of it
    that another process has loaded), the archive is not cached this time: None, so that the
    caller extracts into a folder of its own, and no partial folder is left."""
    a = _archive(tmp_path / "a.zip", {"x.txt": b"one"})
    folder = extracted_once(a, "test", safe_extract)
    (folder / "x.txt").unlink()                    # damaged; and removing it fails below
    real_rmtree = extracted.shutil.rmtree
    monkeypatch.setattr(extracted.shutil, "rmtree",
                        lambda path, ignore_errors=False: None if Path(path) == folder else real_rmtree(path, ignore_errors))
    assert extracted_once(a, "test", safe_extract) is None
    assert _entries(cache) == [folder.name]


def test_the_index_remembers_the_newest_paths(cache, tmp_path, monkeypatch):
    monkeypatch.setattr(extracted, "INDEX_KEEP", 2)
    hashed = []
    real = extracted.archive_key
    monkeypatch.setattr(extracted, "archive_key", lambda path, what: hashed.append(Path(path).name) or real(path, what))
    paths = []
    for i in range(3):
        paths.append(_archive(tmp_path / f"{i}.zip", {"x.txt": b"same"}))
        extracted_once(paths[-1], "test", safe_extract)
        time.sleep(0.01)
    assert len(list((cache / ".index").iterdir())) == 2
    for p in (paths[2], paths[1], paths[0]):
        extracted_once(p, "test", safe_extract)
    assert hashed == ["0.zip", "1.zip", "2.zip", "0.zip"]          # the oldest forgotten, hashed again
