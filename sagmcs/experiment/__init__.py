"""The paper's studies (§5) as grids of ordinary training runs: definitions, trial status and
reports. Running a grid on Ray lives in ``services.run.experiment``.

    study = STUDIES["table1"]
    grid = Grid.create("runs/table1", study, preset="small", seeds=2)
    for trial in grid.trials():
        print(trial.name, trial.status().state)
"""

from sagmcs.experiment.grid import Grid, Trial, TrialStatus
from sagmcs.experiment.studies import PAPER, STUDIES, Study, Variant

__all__ = ["Grid", "Trial", "TrialStatus", "STUDIES", "PAPER", "Study", "Variant"]
