"""Rendering: frames, PNG/GIF writing and the episode recorder (DESIGN §1.8)."""

from __future__ import annotations

import os

import numpy as np
import pytest
from PIL import Image

import sagmcs
from sagmcs.env.render import EpisodeRecorder, render_frame, save_gif, save_png

SIZE = 160  # small frames keep the tests fast; the layout scales with the dpi


@pytest.fixture()
def env():
    return sagmcs.make_env("tiny", num_envs=2, seed=0)


def _rollout(env, steps, seed=0):
    rng = np.random.default_rng(seed)
    _, info = env.reset()
    infos = [info]
    for _ in range(steps):
        actions = rng.integers(0, sagmcs.NUM_ACTIONS, (env.num_envs, env.num_agents))
        *_, info = env.step(actions)
        infos.append(info)
    return infos


def _colours(frame):
    return len(np.unique(frame.reshape(-1, 3), axis=0))


def test_frame_shape_dtype_and_not_blank(env):
    _, info = env.reset()
    frame = render_frame(env, info, size_px=SIZE)
    assert frame.shape == (SIZE, SIZE, 3)
    assert frame.dtype == np.uint8
    assert _colours(frame) > 20
    assert frame.std() > 10
    big = render_frame(env, info)
    assert big.shape == (640, 640, 3)
    for size in (97, 333):
        assert render_frame(env, info, size_px=size).shape == (size, size, 3)


def test_different_states_render_differently(env):
    infos = _rollout(env, 5)
    late = render_frame(env, infos[-1], size_px=SIZE)
    other_env = render_frame(env, infos[-1], index=1, size_px=SIZE)
    no_info = render_frame(env, None, size_px=SIZE)
    env.reset(seed=0)
    early = render_frame(env, None, size_px=SIZE)
    assert not np.array_equal(early, late)
    assert not np.array_equal(late, other_env)
    assert _colours(no_info) > 20
    # Rendering is deterministic: the same state gives the same picture.
    assert np.array_equal(early, render_frame(env, None, size_px=SIZE))


def test_coverage_mask_changes_the_picture(env):
    _, info = env.reset()
    K = env.world.poi_xy.shape[1]
    none = dict(info, covered=np.zeros((env.num_envs, K), bool))
    all_ = dict(info, covered=np.ones((env.num_envs, K), bool))
    assert not np.array_equal(render_frame(env, none, size_px=SIZE),
                              render_frame(env, all_, size_px=SIZE))


def test_bad_arguments(env):
    with pytest.raises(ValueError, match="reset"):
        render_frame(sagmcs.make_env("tiny", num_envs=1, seed=0))
    env.reset()
    with pytest.raises(ValueError, match="index"):
        render_frame(env, index=2)
    with pytest.raises(ValueError, match="size_px"):
        render_frame(env, size_px=8)
    with pytest.raises(ValueError, match="frame"):
        save_png(np.zeros((4, 4), np.uint8), "unused.png")
    with pytest.raises(ValueError, match="frames"):
        save_gif([], "unused.gif")


def test_png_roundtrip_and_no_temp_files(env, tmp_path):
    _, info = env.reset()
    frame = render_frame(env, info, size_px=SIZE)
    path = tmp_path / "a" / "b" / "frame.png"
    assert save_png(frame, path) == path
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size == (SIZE, SIZE)
        assert np.array_equal(np.asarray(im.convert("RGB")), frame)   # PNG is lossless
    save_png(frame[::-1], path)                                         # overwrite in place
    with Image.open(path) as im:
        assert np.array_equal(np.asarray(im.convert("RGB")), frame[::-1])
    assert os.listdir(path.parent) == ["frame.png"]


def test_gif_frames_loop_and_no_temp_files(env, tmp_path):
    infos = _rollout(env, 3)
    frames = [render_frame(env, infos[-1], size_px=SIZE)]
    env.reset(seed=1)
    frames.append(render_frame(env, None, size_px=SIZE))
    frames.append(frames[0][:, ::-1].copy())
    path = tmp_path / "out" / "episode.gif"
    save_gif(frames, path, fps=5)
    with Image.open(path) as im:
        assert im.format == "GIF" and im.size == (SIZE, SIZE)
        assert im.n_frames == 3
        assert im.info.get("loop") == 0
        assert im.info.get("duration") == 200
    assert os.listdir(path.parent) == ["episode.gif"]


def test_recorder_over_a_short_rollout(env, tmp_path):
    rng = np.random.default_rng(0)
    rec = EpisodeRecorder(env, index=1, size_px=SIZE)
    every = EpisodeRecorder(env, every=2, size_px=SIZE)
    _, info = env.reset()
    rec.record(info)
    every.record(info)
    for _ in range(5):
        *_, info = env.step(rng.integers(0, sagmcs.NUM_ACTIONS, (env.num_envs, env.num_agents)))
        rec.record(info)
        every.record(info)
    assert len(rec) == 6 and len(every) == 3                  # t = 0..5 and t = 0, 2, 4
    assert all(f.shape == (SIZE, SIZE, 3) and f.dtype == np.uint8 for f in rec.frames)
    path = rec.save(tmp_path / "rec" / "episode.gif")
    with Image.open(path) as im:
        assert im.n_frames == 6
    assert os.listdir(path.parent) == ["episode.gif"]
    with pytest.raises(ValueError, match="no frames"):
        EpisodeRecorder(env).save(tmp_path / "empty.gif")


def test_recorder_keeps_the_last_step(tmp_path):
    env = sagmcs.make_env("tiny", num_envs=1, seed=3)
    T = env.cfg.episode_length
    assert T > 2
    rec = EpisodeRecorder(env, every=T - 1, size_px=96)
    _, info = env.reset()
    rec.record(info)
    zeros = np.zeros((1, env.num_agents), dtype=np.int64)
    for _ in range(T):
        *_, info = env.step(zeros)
        rec.record(info)
    assert len(rec) == 3                                      # t = 0, T-1 and the final T
