"""Files from elsewhere never run code, paths stay in their folder, secrets never reach a file or a message."""

import pathlib
import string
from urllib.parse import quote

import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tunekit.errors import TunekitError
from tunekit.runfolder import RunFolder
from tunekit.safety import (MASK, UnsafeFileError, check_slug, confined, load_tensors, redact_argv, redact_text, redact_url,
                            url_parts, url_secrets)


class _Payload:
    """Unpickling this touches ``marker``: the stand-in for code a hostile file would run."""

    def __init__(self, marker):
        self.marker = pathlib.Path(marker)

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))


@pytest.fixture
def hostile_pt(tmp_path):
    marker = tmp_path / "code-ran"

    def write(path, wrap=lambda payload: {"format": "tunekit-checkpoint", "fingerprint": {}, "agent": payload}):
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(wrap(_Payload(marker)), path)
        return path

    write.marker = marker
    return write


def test_a_pickled_callable_is_refused_and_never_called(hostile_pt, tmp_path):
    path = hostile_pt(tmp_path / "evil.pt")
    with pytest.raises(UnsafeFileError, match="can run code"):
        load_tensors(path, "checkpoint")
    assert not hostile_pt.marker.exists()


def test_tensors_plain_data_and_tensordicts_load(tmp_path):
    from tensordict import TensorDict

    data = {"w": torch.ones(2, 3), "n": 3, "names": ["a", "b"], "obs": TensorDict({"policy": torch.zeros(4, 2)}, batch_size=[4])}
    torch.save(data, tmp_path / "ok.pt")
    back = load_tensors(tmp_path / "ok.pt", "checkpoint")
    assert torch.equal(back["w"], data["w"]) and back["names"] == ["a", "b"] and back["obs"]["policy"].shape == (4, 2)


@pytest.mark.parametrize("content", [b"", b"not a zip at all", bytes(range(256)) * 4])
def test_a_damaged_file_is_a_clean_error(tmp_path, content):
    (tmp_path / "bad.pt").write_bytes(content)
    with pytest.raises(UnsafeFileError, match="cannot be read"):
        load_tensors(tmp_path / "bad.pt", "checkpoint")


def test_a_run_folders_checkpoint_and_observation_fit_are_read_without_running_code(hostile_pt, tmp_path):
    from tunekit.runs.checkpoint import load_checkpoint, stored_observation

    folder = RunFolder.create("evil", out=tmp_path / "run")
    with pytest.raises(UnsafeFileError):
        load_checkpoint(hostile_pt(folder.checkpoints_dir / "final.pt"))
    hostile_pt(folder.path / "observation.pt", wrap=lambda payload: payload)
    with pytest.raises(UnsafeFileError):
        stored_observation(folder)
    assert not hostile_pt.marker.exists()


def test_a_surrogate_file_with_code_is_refused(hostile_pt, tmp_path):
    from tunekit.data.surrogate import SurrogateFileError, read_surrogate_file

    with pytest.raises(SurrogateFileError, match="can run code"):
        read_surrogate_file(hostile_pt(tmp_path / "s.pt", wrap=lambda payload: {"format": "tunekit-surrogate", "x": payload}))
    assert not hostile_pt.marker.exists()


@pytest.mark.parametrize("pointer", ["/etc/passwd", "../../outside.pt", "../run.json", "sub/../../x.pt"])
def test_latest_never_points_outside_the_checkpoints_folder(tmp_path, pointer):
    folder = RunFolder.create("r", out=tmp_path / "run")
    (tmp_path / "outside.pt").write_bytes(b"x")
    (folder.checkpoints_dir / "LATEST").write_text(pointer + "\n")
    with pytest.raises(UnsafeFileError, match="outside"):
        folder.latest_checkpoint()


def test_latest_naming_a_checkpoint_of_the_folder_is_followed(tmp_path):
    folder = RunFolder.create("r", out=tmp_path / "run")
    target = folder.save_checkpoint({"a": torch.zeros(1)}, "step-1")
    assert folder.latest_checkpoint() == target


def test_a_binary_latest_is_a_clean_error(tmp_path):
    folder = RunFolder.create("r", out=tmp_path / "run")
    (folder.checkpoints_dir / "LATEST").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(TunekitError, match="LATEST"):
        folder.latest_checkpoint()


def test_confined_refuses_absolute_parent_escapes_and_nul(tmp_path):
    assert confined(tmp_path, "a/b", "name") == tmp_path / "a/b"
    for bad in ("/abs", "..", "../x", "a/../../x", "a\x00b"):
        with pytest.raises(UnsafeFileError):
            confined(tmp_path, bad, "name")


@pytest.mark.parametrize("url, shown", [
    ("postgresql://alice:s3cret@db:5432/optuna", "postgresql://alice:***@db:5432/optuna"),
    ("postgresql://alice:p@ss@db/optuna", "postgresql://alice:***@db/optuna"),
    ("postgresql://user:p@ss/w0rdZ@127.0.0.1:1/db", "postgresql://user:***@127.0.0.1:1/db"),
    ("postgresql://user:p%40ss:w/0?rd#@[::1]:5432/db?sslmode=require", "postgresql://user:***@[::1]:5432/db?sslmode=require"),
    ("postgresql://alice:@db/optuna", "postgresql://alice:***@db/optuna"),
    ("postgresql://db/optuna?user=alice&password=s3cret", "postgresql://db/optuna?user=alice&password=***"),
    ("sqlite:///studies/x.db", "sqlite:///studies/x.db"),
    ("postgresql://alice@db/optuna", "postgresql://alice@db/optuna"),
    ("sqlite:////home/a@b/x.db", "sqlite:////home/a@b/x.db"),  # an @ in a path is no userinfo
    ("postgresql://db/optuna?password=s3@cret&user=alice", "postgresql://db/optuna?password=***&user=alice"),
    ("postgresql://u:pw@db/optuna?application_name=me@work", "postgresql://u:***@work"),  # more hidden, never less
    ("sqlite:///a.db,postgresql://u:pw@db/optuna", "sqlite:///a.db,postgresql://u:***@db/optuna"),
])
def test_redact_url_hides_passwords(url, shown):
    assert redact_url(url) == shown


def test_argv_and_messages_are_redacted():
    argv = ["tunekit", "tune", "r.toml", "--storage", "postgresql://u:pw@h/db", "--password", "pw2", "--token=t0k"]
    stored = " ".join(redact_argv(argv))
    assert "pw@" not in stored and "pw2" not in stored and "t0k" not in stored and "postgresql://u:***@h/db" in stored
    assert redact_text("cannot reach 'mysql://u:hunter2@h/db' (refused)") == "cannot reach 'mysql://u:***@h/db' (refused)"


def test_a_driver_error_that_echoes_a_piece_of_the_password_is_redacted():
    url = "postgresql://u:p@ss:w0rd@127.0.0.1:1/db"  # SQLAlchemy reads port 'w0rd@127.0.0.1:1'
    assert url_parts(url).password == "p@ss:w0rd"
    message = redact_text("invalid literal for int() with base 10: 'w0rd@127.0.0.1:1'", url_secrets(url))
    assert "w0rd" not in message and "127.0.0.1" in message


_NAME = st.text(string.ascii_letters + string.digits + "_.-", min_size=1, max_size=12)
_HOST = st.one_of(st.from_regex(r"[a-z][a-z0-9-]{0,10}(\.[a-z0-9-]{1,8}){0,2}", fullmatch=True), st.just("[::1]"),
                  st.tuples(*[st.integers(0, 255)] * 4).map(lambda ip: ".".join(map(str, ip))))
# printable characters, '@ : / %' among them, and percent escapes as people paste them
_PASSWORD = st.lists(st.sampled_from([*string.ascii_letters, *string.digits, *string.punctuation, " ", "%40", "%3A"]),
                     min_size=3, max_size=24).map("".join)


@settings(max_examples=300, deadline=None)
@given(scheme=st.sampled_from(["postgresql", "postgresql+psycopg2", "mysql+pymysql", "oracle"]), user=_NAME,
       password=_PASSWORD, host=_HOST, port=st.none() | st.integers(1, 65535), database=_NAME,
       quoted=st.booleans())
@example(scheme="postgresql", user="user", password="p@ss/w0rdZ", host="127.0.0.1", port=1, database="db", quoted=False)
def test_a_redacted_url_never_shows_its_password_and_keeps_host_port_and_database(scheme, user, password, host, port,
                                                                                  database, quoted):
    written = quote(password, safe="") if quoted else password
    location = f"{host}{'' if port is None else f':{port}'}/{database}"
    url = f"{scheme}://{user}:{written}@{location}"
    shown = f"{scheme}://{user}:{MASK}@{location}"
    assert redact_url(url) == shown
    stored = " ".join(redact_argv(["tunekit", "tune", "r.toml", "--storage", url, f"--storage={url}"]))
    assert stored == f"tunekit tune r.toml --storage {shown} --storage={shown}"
    if not any(c.isspace() for c in written):  # in free text a URL ends at the first space
        assert redact_text(f"cannot open '{url}': refused") == f"cannot open '{shown}': refused"
    if password not in shown and written not in shown:
        assert password not in redact_url(url) and written not in stored


@pytest.mark.parametrize("name", ["../../x", "/abs", "a/b", "a\x00b", "", ".", "..", "-x", "x" * 101, 3, "with space"])
def test_names_that_are_not_slugs_are_refused(name):
    with pytest.raises(TunekitError, match="not a valid name"):
        check_slug(name, "name")


def test_slugs_pass():
    assert check_slug("paper-4_td3.v2", "name") == "paper-4_td3.v2"
