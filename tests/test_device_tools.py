"""The helpers that keep a device call within the tool's limits: trimming wheels and
counting what a call would send."""

import os
import subprocess
import zipfile

import pytest

from experiments import travel_size, trim_wheel


def _wheel(path, members):
    record = "".join(f"{name},sha256=x,{len(data)}\n" for name, data in members.items())
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
        z.writestr("pkg-1.0.dist-info/RECORD", record + "pkg-1.0.dist-info/RECORD,,\n")
    return path


def test_trim_wheel_drops_members_and_their_record_lines(tmp_path):
    path = _wheel(tmp_path / "pkg-1.0-py3-none-any.whl", {
        "pkg/__init__.py": b"x = 1\n", "pkg/big/a.bin": b"a" * 5000,
        "pkg/big/b.bin": b"b" * 3000, "pkg/bigger.py": b"y = 2\n",
        "pkg/tests_data.png": b"p" * 100})
    os.chmod(path, 0o644)
    out = trim_wheel.trim_wheel(str(path), ["pkg/big/", "pkg/tests_"])
    assert (out["members_dropped"], out["members_kept"]) == (3, 3)
    with zipfile.ZipFile(path) as z:
        assert sorted(z.namelist()) == ["pkg-1.0.dist-info/RECORD", "pkg/__init__.py",
                                        "pkg/bigger.py"]
        record = z.read("pkg-1.0.dist-info/RECORD").decode().splitlines()
        assert [line.split(",")[0] for line in record] == [
            "pkg/__init__.py", "pkg/bigger.py", "pkg-1.0.dist-info/RECORD"]
        assert z.read("pkg/bigger.py") == b"y = 2\n"
    assert out["bytes_after"] < out["bytes_before"]
    assert oct(os.stat(path).st_mode & 0o777) == "0o644"  # the temporary file's 0o600 not kept


def test_trim_wheel_refuses_a_prefix_that_matches_nothing(tmp_path):
    path = _wheel(tmp_path / "pkg-1.0-py3-none-any.whl", {"pkg/__init__.py": b""})
    before = path.read_bytes()
    with pytest.raises(ValueError, match=r"no member starts with \['pkg/gone/'\]"):
        trim_wheel.trim_wheel(str(path), ["pkg/", "pkg/gone/"])
    with pytest.raises(ValueError, match="would drop pkg-1.0.dist-info/RECORD"):
        trim_wheel.trim_wheel(str(path), ["pkg-1.0.dist-info/"])
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["pkg-1.0-py3-none-any.whl"]  # no temporary file left


def test_travel_size_counts_tracked_untracked_and_carried_but_not_ignored(tmp_path,
                                                                          monkeypatch):
    def git(*args):
        subprocess.run(["git", "-C", str(tmp_path), *args], check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / ".gitignore").write_text("ignored/\n.whl/\n")
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "a.py").write_bytes(b"a" * 1000)
    git("add", ".")
    (tmp_path / "notes.txt").write_bytes(b"n" * 200)  # untracked, not ignored: travels
    (tmp_path / "ignored").mkdir()
    (tmp_path / "ignored" / "big").write_bytes(b"i" * 10_000)
    (tmp_path / ".whl").mkdir()
    (tmp_path / ".whl" / "w.whl").write_bytes(b"w" * 3000)
    gitignore = len("ignored/\n.whl/\n")
    out = travel_size.travel_bytes(str(tmp_path), [])
    assert out["total"] == 1000 + 200 + gitignore and out["missing"] == []
    out = travel_size.travel_bytes(str(tmp_path), [".whl", "nowhere"])
    assert out["total"] == 1000 + 200 + gitignore + 3000
    assert out["by_folder"][".whl"] == 3000 and out["missing"] == ["nowhere"]
    # Over the limit with the carried wheels, under it without them (a small limit, so that
    # the test writes no 64 MiB file).
    monkeypatch.setattr(travel_size, "LIMIT_BYTES", 1000 + 200 + gitignore + 2999)
    assert travel_size.main(["--root", str(tmp_path), ".whl"]) == 1
    assert travel_size.main(["--root", str(tmp_path)]) == 0
