import dataclasses

from pipspose.configs.run_presets import RUN_PRESETS, SYNTH_PRESET, RunConfig, run_preset


def test_every_run_preset_round_trips_and_has_synthetic_data():
    for name, cfg in RUN_PRESETS.items():
        assert cfg.preset == name
        assert RunConfig.from_dict(cfg.to_dict()) == cfg
        assert name in SYNTH_PRESET  # `pipspose experiment --preset NAME` finds its data


def test_small_is_tiny_with_group_i_and_more_steps():
    tiny, small = run_preset("tiny"), run_preset("small")
    diff = {
        f.name
        for f in dataclasses.fields(RunConfig)
        if getattr(tiny, f.name) != getattr(small, f.name)
    }
    assert diff == {"preset", "field", "sampler", "teacher", "student"}
    assert small.sampler == tiny.sampler.replace(omega=0.8)
    assert small.field == tiny.field.replace(group="I")
    assert (small.teacher.max_steps, small.student.max_steps) == (2000, 1000)
    assert small.sampler_train == tiny.sampler_train and SYNTH_PRESET["small"] == "tiny"
