"""The presets are named once, in the torch-free ``pipspose.configs`` (so the CLI's
parsers start fast), and agree with what they configure."""

from __future__ import annotations

import subprocess
import sys


def _imported_by(code: str) -> str:
    """What ``code`` (run in a fresh interpreter) prints."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_configs_and_cli_parsers_import_without_torch() -> None:
    code = (
        "import sys; import pipspose.cli as c; c.build_parser(); "
        "import pipspose.configs.run_presets, pipspose.configs.synth_presets; "
        "heavy = [m for m in ('torch', 'trimesh', 'scipy', 'numba') if m in sys.modules]; "
        "print(heavy)"
    )
    assert _imported_by(code) == "[]"


def test_synthetic_names_match_the_generator() -> None:
    from pipspose.configs.synth_presets import SPLITS, SYNTH_CATEGORIES
    from pipspose.data.synthetic import scenes, shapes

    assert tuple(shapes.MAKERS) == SYNTH_CATEGORIES
    assert tuple(scenes.SUBSETS) == SPLITS


def test_moved_configs_are_the_same_objects() -> None:
    from pipspose.configs import augment_config, rgb_inputs, sampler_presets, trainer_config
    from pipspose.models import sampler
    from pipspose.nn import colour
    from pipspose.training import augment, trainer

    assert sampler.SamplerConfig is sampler_presets.SamplerConfig
    assert trainer.TrainerConfig is trainer_config.TrainerConfig
    assert augment.CloudAugment is augment_config.CloudAugment
    assert colour.rgb_input_dim is rgb_inputs.rgb_input_dim


def test_the_predict_path_skips_scipy_stats_and_numba() -> None:
    """One ``pipspose predict`` imports torch but neither scipy.stats (~1 s) nor numba
    (~0.6 s with its cache): guards the command's cold start."""
    code = (
        "import sys, torch; import pipspose.commands.predict_cmd, pipspose.pose.api, "
        "pipspose.pose.estimator; from pipspose.data.pointsample import "
        "farthest_point_indices as f; f(torch.rand(500, 3), 64, torch.Generator()); "
        "print([m for m in ('scipy.stats', 'numba') if m in sys.modules])"
    )
    assert _imported_by(code) == "[]"
