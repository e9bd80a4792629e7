"""Dataset directories: atomic writes and every validation failure with its message."""

import json
import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_bv.data import (
    DatasetChecksumError,
    DatasetEnvMismatchError,
    DatasetExistsError,
    DatasetMetadata,
    DatasetMetadataError,
    DatasetMissingFileError,
    DatasetSchemaError,
    DatasetValueError,
    content_checksum,
    load_dataset,
    make_replay_buffer,
    save_dataset,
)
from torchrl_bv.data.storage import METADATA_FILE, TENSORS_DIR
from torchrl_bv.data.synthetic import example_predator_prey_transitions, example_transitions


def _meta(env_name="lunar_lander"):
    return DatasetMetadata(env_name=env_name, operator="test", seed=0)


@pytest.fixture
def dataset(tmp_path):
    data = example_transitions(episode_length=[6, 4, 5])
    return save_dataset(data, tmp_path / "ds", metadata=_meta()), data


def test_round_trip(dataset):
    path, data = dataset
    ds = load_dataset(path, env_name="LunarLander-v3")
    assert len(ds) == 15 and ds.num_episodes == 3 and ds.metadata.size == 15
    for key in data.keys(include_nested=True, leaves_only=True):
        assert torch.equal(ds.data.get(key), data.get(key))
    assert ds.metadata.checksum == content_checksum(data)
    assert sorted(os.listdir(path)) == [METADATA_FILE, TENSORS_DIR]
    assert sorted(os.listdir(path.parent)) == ["ds"]  # no temporary left over


def test_round_trip_multi_agent(tmp_path):
    data = example_predator_prey_transitions(num_episodes=2, episode_length=25)
    path = save_dataset(data, tmp_path / "pp", metadata=_meta("predator_prey"))
    ds = load_dataset(path, env_name="predator_prey")
    assert torch.equal(
        ds.data["next", "adversary", "observation"], data["next", "adversary", "observation"]
    )


def test_checksum_is_content_sensitive():
    data = example_transitions()
    ref = content_checksum(data)
    other = data.clone()
    other["step"][3] += 1
    assert content_checksum(other) != ref
    assert content_checksum(data.clone()) == ref


def test_missing_directory(tmp_path):
    with pytest.raises(DatasetMissingFileError, match="nowhere: no such dataset directory"):
        load_dataset(tmp_path / "nowhere")


def test_missing_metadata(dataset):
    path, _ = dataset
    (path / METADATA_FILE).unlink()
    with pytest.raises(DatasetMissingFileError, match=r"ds: missing metadata.json"):
        load_dataset(path)


def test_missing_tensor_file(dataset):
    path, _ = dataset
    (path / TENSORS_DIR / "next" / "reward.memmap").unlink()
    with pytest.raises(
        DatasetMissingFileError, match=r"ds: missing tensor file tensors/next/reward.memmap"
    ):
        load_dataset(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "metadata.json: not valid JSON"),
        ("[1, 2]", "metadata.json: expected a JSON object"),
    ],
)
def test_unreadable_metadata(dataset, text, message):
    path, _ = dataset
    (path / METADATA_FILE).write_text(text)
    with pytest.raises(DatasetMetadataError, match=message):
        load_dataset(path)


def test_incomplete_or_foreign_metadata(dataset):
    path, _ = dataset
    raw = json.loads((path / METADATA_FILE).read_text())
    del raw["checksum"]
    (path / METADATA_FILE).write_text(json.dumps(raw))
    with pytest.raises(DatasetMetadataError, match=r"missing fields \['checksum'\]"):
        load_dataset(path)
    raw["checksum"], raw["format_version"] = "0", 99
    (path / METADATA_FILE).write_text(json.dumps(raw))
    with pytest.raises(DatasetMetadataError, match="version 99, expected"):
        load_dataset(path)
    raw["format_version"], raw["env_name"] = 1, "CartPole-v1"
    (path / METADATA_FILE).write_text(json.dumps(raw))
    with pytest.raises(DatasetMetadataError, match="unknown environment 'CartPole-v1'"):
        load_dataset(path)


def test_checksum_mismatch(dataset):
    path, _ = dataset
    obs = np.memmap(path / TENSORS_DIR / "observation.memmap", dtype=np.float32, mode="r+")
    obs[5] += 1.0
    obs.flush()
    with pytest.raises(
        DatasetChecksumError, match="ds: content checksum .* differs from the recorded"
    ):
        load_dataset(path)
    assert len(load_dataset(path, verify_checksum=False)) == 15


def test_nan_and_inf_are_counted(dataset):
    path, _ = dataset
    act = np.memmap(path / TENSORS_DIR / "action.memmap", dtype=np.float32, mode="r+")
    act[7] = np.nan  # row 3, column 1
    act[12] = np.inf  # row 6
    act.flush()
    with pytest.raises(
        DatasetValueError, match=r"ds: 'action' holds 2 NaN/inf value\(s\), first at index 3$"
    ):
        load_dataset(path)


def _write_raw(path, data, env_name="lunar_lander"):
    """A dataset directory written without save_dataset's validation."""
    path.mkdir()
    data.memmap(prefix=path / TENSORS_DIR)
    meta = _meta(env_name)
    meta.size, meta.checksum = data.shape[0], content_checksum(data)
    (path / METADATA_FILE).write_text(meta.to_json())
    return path


def test_wrong_shape(tmp_path):
    data = example_transitions()
    data["action"] = torch.zeros(10, 3)
    path = _write_raw(tmp_path / "ds", data)
    with pytest.raises(
        DatasetSchemaError, match=r"'action' is float32\[10, 3\], expected float32\[10, 2\]"
    ):
        load_dataset(path)


def test_wrong_dtype(tmp_path):
    data = example_transitions()
    data["episode"] = data["episode"].to(torch.int32)
    path = _write_raw(tmp_path / "ds", data)
    with pytest.raises(DatasetSchemaError, match=r"'episode' is int32\[10\], expected int64\[10\]"):
        load_dataset(path)


def test_wrong_keys(tmp_path):
    data = example_transitions().exclude(("next", "truncated"))
    data["extra"] = torch.zeros(10)
    path = _write_raw(tmp_path / "ds", data)
    # the tensor file check comes first and names the missing file
    with pytest.raises(DatasetMissingFileError, match="tensors/next/truncated.memmap"):
        load_dataset(path)
    with pytest.raises(
        DatasetSchemaError, match=r"missing tensors \[\], unexpected tensors \['extra'\]"
    ):
        save_dataset(
            example_transitions().set("extra", torch.zeros(10)), tmp_path / "x", metadata=_meta()
        )


def test_size_mismatch(dataset):
    path, _ = dataset
    raw = json.loads((path / METADATA_FILE).read_text())
    raw["size"] = 16
    (path / METADATA_FILE).write_text(json.dumps(raw))
    with pytest.raises(DatasetSchemaError, match=r"batch size \[15\], expected \[16\]"):
        load_dataset(path)


def test_other_environment(dataset):
    path, _ = dataset
    with pytest.raises(
        DatasetEnvMismatchError,
        match=r"ds: collected on 'LunarLander-v3' \(lunar_lander\), but 'simple_tag_v[34]' "
        r"\(predator_prey\) was requested",
    ):
        load_dataset(path, env_name="predator_prey")


def test_save_refuses_nan_and_existing(tmp_path, dataset):
    path, data = dataset
    bad = data.clone()
    bad["next", "observation"][2, 0] = float("nan")
    with pytest.raises(DatasetValueError, match="'next/observation' holds 1 NaN/inf"):
        save_dataset(bad, tmp_path / "bad", metadata=_meta())
    assert not (tmp_path / "bad").exists()
    with pytest.raises(DatasetExistsError, match="ds: already exists"):
        save_dataset(data, path, metadata=_meta())


def test_overwrite_replaces(dataset):
    path, _ = dataset
    other = example_transitions(episode_length=[3, 3], seed=4)
    save_dataset(other, path, metadata=_meta(), overwrite=True)
    assert len(load_dataset(path)) == 6
    assert sorted(os.listdir(path.parent)) == ["ds"]


def test_overwrite_refuses_what_is_not_a_dataset(tmp_path):
    data = example_transitions()
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "thesis.tex").write_text("x")
    with pytest.raises(DatasetExistsError, match="notes: is a non-empty directory without"):
        save_dataset(data, tmp_path / "notes", metadata=_meta(), overwrite=True)
    assert (tmp_path / "notes" / "thesis.tex").read_text() == "x"
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetExistsError, match="file: exists and is not a directory"):
        save_dataset(data, tmp_path / "file", metadata=_meta(), overwrite=True)
    (tmp_path / "empty").mkdir()
    assert (
        len(load_dataset(save_dataset(data, tmp_path / "empty", metadata=_meta(), overwrite=True)))
        == 10
    )


def test_interrupted_write_leaves_no_valid_directory(tmp_path, dataset, monkeypatch):
    path, data = dataset

    def crash(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(DatasetMetadata, "to_json", crash)
    with pytest.raises(KeyboardInterrupt):
        save_dataset(data, tmp_path / "new", metadata=_meta())
    with pytest.raises(KeyboardInterrupt):
        save_dataset(example_transitions(seed=9), path, metadata=_meta(), overwrite=True)
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["ds"]  # no "new", no temporary
    torch.testing.assert_close(load_dataset(path).data["observation"], data["observation"])


def test_replay_buffer_wraps_without_copy(dataset):
    path, _ = dataset
    ds = load_dataset(path)
    torch.manual_seed(0)
    rb = ds.replay_buffer(batch_size=7)
    assert rb.storage._storage is ds.data  # the memory-mapped dataset itself
    sample = rb.sample()
    idx = sample["index"]
    torch.testing.assert_close(sample["observation"], ds.data["observation"][idx])
    assert sample.batch_size == (7,)
    copy = make_replay_buffer(
        ds.data, batch_size=4, storage="lazy_memmap", scratch_dir=path.parent / "rb"
    )
    assert len(copy) == 15
    # a seed gives reproducible batches from the buffer's own generator
    torch.manual_seed(123)
    global_state = torch.get_rng_state()
    a = make_replay_buffer(ds.data, batch_size=5, seed=7).sample()["index"]
    b = make_replay_buffer(ds.data, batch_size=5, seed=7).sample()["index"]
    assert torch.equal(a, b) and torch.equal(torch.get_rng_state(), global_state)
    other = [make_replay_buffer(ds.data, batch_size=5, seed=s).sample()["index"] for s in range(5)]
    assert any(not torch.equal(a, o) for o in other)
    with pytest.raises(ValueError, match="storage: expected 'wrap'"):
        make_replay_buffer(ds.data, batch_size=4, storage="disk")
    assert isinstance(ds.data, TensorDict)
