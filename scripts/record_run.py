"""Copy a finished run's summary into results/ and write its info.json (`silo.experiments.recording`).

    python scripts/record_run.py RUN_FOLDER results/runs/<task>/<name> \
        --machine "2-core AMD EPYC VM, no GPU (host A)" --recreate "silo train ..." [--note TEXT]...

Refuses a run without final_eval.json (not finished) or an existing DEST (`error: ...`, exit 2).
`silo experiments table1|ablations` records the runs of its sweeps the same way.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from silo.experiments.recording import RecordError, describe_host, record_run


def main() -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("dest", type=Path)
    p.add_argument("--machine", default=None, help="where it ran (default: this host's CPU count and model)")
    p.add_argument("--recreate", required=True)
    p.add_argument("--note", action="append", default=[])
    args = p.parse_args()
    try:
        record_run(args.run, args.dest, args.machine or describe_host(), args.recreate, notes=args.note)
    except RecordError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("recorded", args.dest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
