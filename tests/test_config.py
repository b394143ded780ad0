"""Config tree: presets, files, overrides and validation at the boundary."""

import json

import pytest

from sagmcs.config import PRESETS, ConfigError, ModelConfig, config_hash, load_config, preset


@pytest.mark.parametrize("name", PRESETS)
def test_presets_are_complete_and_valid(name):
    cfg = preset(name)
    assert cfg.preset == name
    assert cfg.env.r_cov <= cfg.env.r_obs
    assert cfg.env.window == 2 * cfg.env.r_obs + 1


def test_paper_preset_matches_design():
    env = preset("paper").env
    assert (env.num_uavs, env.num_pois, env.num_stations) == (20, 120, 3)
    assert (env.num_disc_obstacles, env.num_rect_obstacles) == (20, 30)
    assert (env.map_size, env.r_cov, env.r_obs, env.r_comm, env.r_charge) == (200, 10, 13, 18, 5)
    assert (env.satellite_size, env.satellite_period, env.episode_length) == (40, 5, 100)
    assert env.comm_dropout == 0.5 and env.window == 27 and env.self_dim == 11
    ln = preset("paper").learning
    assert (ln.lr, ln.batch_size, ln.gamma, ln.target_update_interval) == (1e-4, 256, 0.99, 20)


@pytest.mark.parametrize("scale,r_obs,L", [(0.5, 7, 100), (1.0, 13, 200), (1.5, 20, 300), (2.0, 26, 400)])
def test_scale_factor_table2(scale, r_obs, L):
    env = load_config("paper", [f"env.scale={scale}"]).env
    assert env.r_obs == r_obs and env.map_size == L
    assert env.r_cov == pytest.approx(10 * scale) and env.meters_per_cell == pytest.approx(2.5 / scale)


def test_overrides_and_nested_fields():
    cfg = load_config("tiny", ["env.num_uavs=5", "env.energy.e0=0.25", "model.soft=false",
                               "env.poi_data_range=[2, 4]"])
    assert cfg.env.num_uavs == 5 and cfg.env.energy.e0 == 0.25 and cfg.model.soft is False
    assert cfg.env.poi_data_range == (2.0, 4.0)
    assert preset("tiny").env.num_uavs != 5  # presets are not mutated


def test_the_preset_is_not_a_set_override():
    """--set preset=tiny would label the paper's values "tiny" (and hash them as such)."""
    with pytest.raises(ConfigError, match="choose the preset with --preset"):
        load_config("paper", ["preset=tiny"])


def test_an_empty_config_file_is_refused(tmp_path):
    (tmp_path / "empty.yaml").write_text("\n")
    with pytest.raises(ConfigError, match="empty.yaml is empty"):
        load_config(str(tmp_path / "empty.yaml"))


def test_yaml_and_json_files(tmp_path):
    y = tmp_path / "c.yaml"
    y.write_text("preset: small\nenv:\n  num_pois: 30\n  comm_dropout: 0.1\n")
    cfg = load_config(y)
    assert cfg.preset == "small" and cfg.env.num_pois == 30 and cfg.env.comm_dropout == 0.1
    j = tmp_path / "c.json"
    j.write_text(json.dumps({**cfg.to_dict(), "config_hash": config_hash(cfg)}))
    again = load_config(j)
    assert again == cfg and config_hash(again) == config_hash(cfg)


@pytest.mark.parametrize("override,field", [
    ("env.comm_dropout=1.5", "env.comm_dropout"),
    ("env.comm_dropout=-0.1", "env.comm_dropout"),
    ("env.num_uavs=0", "env.num_uavs"),
    ("env.num_pois=-3", "env.num_pois"),
    ("env.coverage_radius=14", "env.coverage_radius"),
    ("env.num_uavs=30000", "env.num_uavs"),
    ("env.disc_radius_range=[5, 2]", "env.disc_radius_range"),
    ("env.episode_length=2.5", "env.episode_length"),
    ("env.scale=abc", "env.scale"),
    ("env.bogus=1", "env.bogus"),
    ("bogus.x=1", "bogus"),
    ("learning.gamma=2", "learning.gamma"),
    ("learning.checkpoint_interval_s=-1", "learning.checkpoint_interval_s"),
    ("learning.lr_drop_at=1.5", "learning.lr_drop_at"),
    ("learning.lr_drop_factor=0", "learning.lr_drop_factor"),
    ("learning.lr_drop_factor=2", "learning.lr_drop_factor"),
    ("model.kind=transformer", "model.kind"),
    ("replay.min_size=100000", "replay.min_size"),
    ("services.grpc_port=70000", "services.grpc_port"),
    ("services.learner_threads=-1", "services.learner_threads"),
    ("services.sample_batches=0", "services.sample_batches"),
])
def test_invalid_values_name_the_field(override, field):
    with pytest.raises(ConfigError) as err:
        load_config("paper", [override])
    message = str(err.value)
    assert message.startswith(field) and "\n" not in message


def test_unknown_key_in_file_is_rejected(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env:\n  num_uav: 3\n")
    with pytest.raises(ConfigError, match="env.num_uav: unknown key"):
        load_config(bad)


def test_missing_file_and_unknown_preset():
    with pytest.raises(ConfigError, match="neither a preset"):
        load_config("no-such-file.yaml")
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("huge")


@pytest.mark.parametrize("overrides,field", [
    (["reward.energy_factor=sometimes"], "reward.energy_factor"),
    (["reward.battery_potential=-1"], "reward.battery_potential"),
    (["reward.station_potential=-0.5"], "reward.station_potential"),
    (["reward.need_threshold=0"], "reward.need_threshold"),
    (["reward.need_threshold=1.5"], "reward.need_threshold"),
    (["reward.shaping_discount=1.5"], "reward.shaping_discount"),
    # shaping on: the discount must be learning.gamma (0.99 on paper)
    (["reward.battery_potential=1", "reward.shaping_discount=0.9"], "reward.shaping_discount"),
    (["reward.station_potential=1", "reward.shaping_discount=0.95"], "reward.shaping_discount"),
    (["reward.battery_potential=1", "learning.gamma=0.9"], "reward.shaping_discount"),
    (["learning.explore_to_station_below=1.5"], "learning.explore_to_station_below"),
    (["learning.explore_to_station_below=-0.1"], "learning.explore_to_station_below"),
])
def test_invalid_reward_shaping_values_name_the_field(overrides, field):
    with pytest.raises(ConfigError) as err:
        load_config("paper", overrides)
    message = str(err.value)
    assert message.startswith(field + ":") and "\n" not in message


def test_shaping_discount_must_match_gamma_only_when_shaping_is_on():
    # tiny has learning.gamma = 0.9 and the default shaping_discount 0.99: fine while shaping is off
    cfg = load_config("tiny")
    assert cfg.learning.gamma != cfg.reward.shaping_discount
    with pytest.raises(ConfigError, match=r"^reward\.shaping_discount: .*learning\.gamma"):
        load_config("tiny", ["reward.battery_potential=20"])
    with pytest.raises(ConfigError, match=r"^reward\.shaping_discount: .*learning\.gamma"):
        load_config("small", ["learning.gamma=0.95"])        # small shapes, with γ 0.99
    cfg = load_config("tiny", ["reward.battery_potential=20", "reward.station_potential=5",
                               "reward.need_threshold=1.0", "reward.shaping_discount=0.95",
                               "learning.gamma=0.95", "reward.energy_factor=positive",
                               "learning.explore_to_station_below=0.3"])
    assert cfg.reward.battery_potential == 20 and cfg.reward.shaping_discount == 0.95
    assert cfg.reward.energy_factor == "positive"
    assert cfg.learning.explore_to_station_below == 0.3
    # the new defaults are the paper's (no shaping, 1/e everywhere, uniform exploration)
    d = load_config("paper")
    assert (d.reward.energy_factor, d.reward.battery_potential, d.reward.station_potential,
            d.learning.explore_to_station_below) == ("all", 0.0, 0.0, 0.0)


@pytest.mark.parametrize("override, message", [
    ("env.num_uavs=.inf", "env.num_uavs: expected an integer, got inf"),
    ("env.num_uavs=-.inf", "env.num_uavs: expected an integer, got -inf"),
    ("env.num_uavs=.nan", "env.num_uavs: expected an integer, got nan"),
    ("learning.lr=.nan", "learning.lr: expected a finite number, got nan"),
    ("reward.no_cover_penalty=.inf", "reward.no_cover_penalty: expected a finite number"),
    ("learning.lr=1" + "0" * 400, "learning.lr: expected a finite number"),
    ("env.poi_data_range=[1, .inf]", "env.poi_data_range: expected a pair"),
])
def test_non_finite_overrides_name_the_field(override, message):
    with pytest.raises(ConfigError) as err:
        load_config("tiny", [override])
    assert message in str(err.value)


def test_exponent_notation_without_a_dot_is_a_number():
    """YAML 1.1 reads 3e-3 as a string; --set and config files accept it for numeric fields."""
    cfg = load_config("tiny", ["learning.lr=3e-3", "learning.episodes=2E3"])
    assert cfg.learning.lr == 0.003 and cfg.learning.episodes == 2000
    with pytest.raises(ConfigError, match="learning.episodes: expected an integer"):
        load_config("tiny", ["learning.episodes=25e-1"])
    with pytest.raises(ConfigError, match="model.kind"):
        load_config("tiny", ["model.kind=1e3"])


def test_local_first_stride_is_one_or_two():
    assert load_config("tiny").model.local_first_stride == 1          # the paper's
    assert load_config("tiny", ["model.local_first_stride=2"]).model.local_first_stride == 2
    with pytest.raises(ConfigError, match=r"^model\.local_first_stride: must be 1 or 2, got 3"):
        load_config("tiny", ["model.local_first_stride=3"])


def test_stored_configs_with_updates_per_episode_get_the_same_replay_ratio():
    """Configs stored before replay.samples_per_insert was the one replay-ratio knob still load,
    with the ratio their serial trainer obeyed: updates × batch / T."""
    from sagmcs.config import config_from_dict
    old = preset("small").to_dict()
    old["learning"]["updates_per_episode"] = 10
    old["replay"]["samples_per_insert"] = 10.0          # ignored then by the serial trainer
    cfg = config_from_dict(old, stored=True)
    assert cfg.replay.samples_per_insert == pytest.approx(10 * 64 / 100)
    assert cfg.updates_per_episode == pytest.approx(10)


def test_stored_configs_take_schema_defaults_for_fields_added_since():
    """A checkpoint's config lacks options added later: they take the schema default (off), not a
    preset's later choice (small turned model.station_features on after such checkpoints)."""
    from sagmcs.config import config_from_dict
    old = preset("small").to_dict()
    del old["model"]["station_features"]
    assert config_from_dict(old, stored=True).model.station_features is False
    assert config_from_dict(old).model.station_features is True
    assert config_from_dict(preset("small").to_dict(), stored=True) == preset("small")


def test_paper_cpu_is_the_papers_world_with_cpu_learning_settings():
    """paper-cpu's env is paper's exactly, its reward too but for the learner-only shaping
    (which the reported reward and metrics leave out); only learning settings differ."""
    import dataclasses
    paper, cpu = preset("paper"), preset("paper-cpu")
    assert cpu.env == paper.env
    shaping = {"battery_potential", "station_potential", "need_threshold", "shaping_discount"}
    differ = {f.name for f in dataclasses.fields(paper.reward)
              if getattr(paper.reward, f.name) != getattr(cpu.reward, f.name)}
    assert differ and differ <= shaping
    assert cpu.model.shared_satellite and cpu.model.station_features
    assert cpu.learning.precision == "auto" and cpu.learning.lr_final_fraction < 1


def test_local_second_channels_is_a_positive_int():
    import torch
    from sagmcs.models import build_model
    from sagmcs.models.blocks import PAPER_LOCAL_SECOND_CHANNELS
    assert ModelConfig().local_second_channels == PAPER_LOCAL_SECOND_CHANNELS == 32  # the paper's
    assert load_config("paper-cpu").model.local_second_channels == 32    # measured: results.md
    assert load_config("paper").model.local_second_channels == 32
    cfg = load_config("tiny", ["model.local_second_channels=16"])
    conv2 = [m for m in build_model(cfg.model, cfg.env).encoder.local_net.modules()
             if isinstance(m, torch.nn.Conv2d)][1]
    assert conv2.out_channels == 16
    with pytest.raises(ConfigError, match=r"^model\.local_second_channels: "):
        load_config("tiny", ["model.local_second_channels=0"])
