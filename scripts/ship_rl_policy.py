"""Copy a trained policy folder into the package as a shipped policy (``rl:NAME``).

    python scripts/ship_rl_policy.py RUN_FOLDER NAME --command "cryo-gym rl train ..."
        [--note TEXT]

Copies ``policy.npz``, ``vecnormalize.json`` and ``config.json`` of RUN_FOLDER (e.g. a
run's ``best/``) to ``controllers/rl/policies/NAME/``. The copied ``config.json`` keeps what
loading and the record need (algorithm, env keywords, residual, normalisation, validation
scores, versions, git commit) and replaces the machine's paths: ``hyperparams_file`` by the
shipped file's package path, ``command`` by ``--command`` (the command that rebuilds the
policy), and gets ``shipped_name`` and ``note``.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from cryo_gym.jsonio import dumps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder")
    ap.add_argument("name")
    ap.add_argument("--command", required=True, help="the training command that rebuilds it")
    ap.add_argument("--note", default="", help="a line about how it was chosen")
    args = ap.parse_args()
    src = Path(args.folder)
    dst = Path(__file__).resolve().parent.parent / "controllers" / "rl" / "policies" / args.name
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("policy.npz", "vecnormalize.json"):
        shutil.copyfile(src / name, dst / name)
    record = json.loads((src / "config.json").read_text())
    record["hyperparams_file"] = f"controllers/rl/configs/{record['algo']}.yml"
    record["command"] = args.command
    record["shipped_name"] = args.name
    record["note"] = args.note
    record.pop("learning_curves", None)
    (dst / "config.json").write_text(dumps(record, indent=2) + "\n")
    sizes = {p.name: p.stat().st_size for p in dst.iterdir()}
    print(f"rl:{args.name} <- {src}: {sizes}")


if __name__ == "__main__":
    main()
