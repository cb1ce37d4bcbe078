"""Stage ``check_config``: refuse a bad ``params.yaml`` before any stage removes its outputs.

DVC deletes a stage's outputs right before it runs the stage. When ``dvc exp run -S
ocp.dt=-1`` composed a bad value, the first stage whose parameters changed lost its
outputs and only then failed its own validation. This stage sits upstream of every
other (``sysid_record`` depends on its output, and everything depends on
``sysid_record``), depends on the whole ``params.yaml``, and runs every check a stage
would run on the configuration alone (the schema, rig included; the OCP and its window box; the
success windows); a bad value stops ``dvc repro`` here, one line naming the key, with
every output of the last good run in place. Its output is constant, so passing it
never invalidates a downstream stage.

    python -m rwip.stages.check_config --params params.yaml
    python -m rwip.stages.check_config scale=quick ocp.dt=-1      (overrides on conf/)
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import yaml

from rwip.config import validate
from rwip.config.load import compose_dict
from rwip.errors import ConfigError
from rwip.paths import Paths

#: The stage's only output (in ``Paths.check_config``); its bytes never change (see above).
STAMP = "valid.txt"
STAMP_TEXT = "params.yaml passed rwip.stages.check_config\n"


def run(cfg: Any) -> dict[str, Any]:
    """Every configuration-only check of the stages, on a validated configuration.

    Raises
    ------
    ConfigError
        The first problem, naming its key.
    """
    from rwip.criteria import window_length
    from rwip.evaluation.rollout import RolloutSettings
    from rwip.ocp import OcpProblem
    from rwip.ocp.generate import expert_box

    problem = OcpProblem.from_config(cfg.ocp)
    n = problem.n_steps + 1
    window_length(n, cfg.ocp.dt, cfg.evaluate.success.window, "evaluate.success.window")
    # Before the box, which is made of filter.final: the error names the key to change.
    window_length(n, cfg.ocp.dt, cfg.filter.final.window, "filter.final.window")
    box = expert_box(cfg)
    if box is not None:
        problem.window_box(box)
    RolloutSettings.from_config(cfg)
    return {}


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    try:
        if args[:1] == ["--params"]:
            path = Path(args[1])
            if not path.exists():
                raise ConfigError(str(path), f"not found (write it with `python -m rwip.config > {path}`)")
            try:
                raw = yaml.safe_load(path.read_text())
            except yaml.YAMLError as exc:
                raise ConfigError(str(path), f"not valid YAML ({str(exc).splitlines()[0]})") from None
            if not isinstance(raw, dict):
                raise ConfigError(str(path), "not a mapping of configuration sections")
        else:
            raw = compose_dict(args)
        run(validate(raw))
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        raise SystemExit(2) from None
    stamp = Paths.tracked().check_config(write=True) / STAMP
    stamp.parent.mkdir(parents=True, exist_ok=True)
    if not stamp.exists() or stamp.read_text() != STAMP_TEXT:
        stamp.write_text(STAMP_TEXT)
    print("check_config: the configuration is valid")


if __name__ == "__main__":
    main()
