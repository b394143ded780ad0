"""The ``sagmcs`` console script: the simulator's CLI (``sagmcs.cli``) plus the service commands
that need gRPC, which the ``sagmcs`` package itself never imports.

    sagmcs query status --target 127.0.0.1:50051      # → services.query
    sagmcs serve --run-dir runs/tiny                  # → services.serve_run
    sagmcs train --preset tiny                        # → services.launcher (Ray)
    sagmcs train --serial --preset tiny               # → sagmcs.cli
    sagmcs env rollout --preset paper                 # → sagmcs.cli
"""

from __future__ import annotations

import sys

def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "query":
        from services.query import main as query_main
        return query_main(argv[1:])
    if argv[:2] == ["bench", "system"]:
        from services.bench_system import main as bench_main
        return bench_main(argv[2:])
    if argv and argv[0] == "serve":
        from services.serve_run import main as serve_main
        return serve_main(argv[1:])
    if argv and argv[0] == "train" and "--serial" not in argv[1:]:
        from services.launcher import main as train_main
        return train_main(argv[1:])
    from sagmcs.cli import main as sagmcs_main
    return sagmcs_main(argv)


if __name__ == "__main__":
    sys.exit(main())
