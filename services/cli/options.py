"""Options shared by several commands (typer ``Annotated`` types)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="Log warnings only.")]
DatasetArg = Annotated[
    str, typer.Argument(metavar="DATASET", help="A dataset folder, or a dataset/job id.")
]
ReportOpt = Annotated[
    bool,
    typer.Option(help="End with the report (OUT/report/report.html: heatmap, modes, renders)."),
]
OverwriteOpt = Annotated[
    bool,
    typer.Option(
        "--overwrite", help="Replace an existing dataset in the output folder (else refused)."
    ),
]


DataDirOpt = Annotated[
    Path | None,
    typer.Option(
        "--data-dir",
        envvar="PLACEIT_DATA_DIR",
        help="Data folder (datasets, checkpoints, SQLite catalogue). Default ./placeit-data.",
        show_default=False,
    ),
]
DatabaseUrlOpt = Annotated[
    str | None,
    typer.Option(
        "--database-url",
        envvar="PLACEIT_DATABASE_URL",
        help="Catalogue database URL (sqlite:///… or postgresql+psycopg://…). "
        "Default: SQLite in the data folder.",
        show_default=False,
    ),
]
ExecutorOpt = Annotated[
    str,
    typer.Option(
        "--executor",
        help="auto (Ray runtime if installed, else local), local, ray or ray-task.",
    ),
]
RayAddressOpt = Annotated[
    str | None,
    typer.Option(
        "--ray-address",
        envvar="RAY_ADDRESS",
        help="Ray cluster address (default: RAY_ADDRESS, else a local Ray instance).",
        show_default=False,
    ),
]
