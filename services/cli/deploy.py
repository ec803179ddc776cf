"""``placeit deploy``: simulated pick-and-place of a QDGP dataset's pairs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from placeit.cli.app import app
from placeit.cli.catalogue import dataset_folder
from placeit.cli.options import DatabaseUrlOpt, DataDirOpt, DatasetArg, JsonOpt
from placeit.cli.output import console, fail, print_json, progress_bar, validated
from placeit.cli.run import GRASP_CACHE_FOLDER
from placeit.schemas.deploy import DEPLOY_WORLDS, DeploySelect, DeployWorld
from placeit.schemas.limits import MAX_DEPLOY_EPISODES, MAX_DEPLOY_GRASP_TRIES


@app.command()
def deploy(
    ident: DatasetArg,
    n: Annotated[
        int,
        typer.Option("--n", min=1, max=MAX_DEPLOY_EPISODES, help="Episodes per world."),
    ] = 20,
    select: Annotated[
        str,
        typer.Option(
            help="Targets: robust, random (whatever their DR label), non_robust (DR did not "
            "pass them) or all."
        ),
    ] = "robust",
    world: Annotated[
        list[str] | None,
        typer.Option(help="mujoco or bullet-dr (repeat for both; default: both)."),
    ] = None,
    grasp_tries: Annotated[
        int,
        typer.Option(
            min=1,
            max=MAX_DEPLOY_GRASP_TRIES,
            help="(grasp, pick pose) alternatives an episode tries until one is reachable "
            "and planned (1: only the first).",
        ),
    ] = 8,
    pick_budget: Annotated[
        int, typer.Option(help="Evaluations of the pick-side table-top search (cached).")
    ] = 1000,
    pick_dr_trials: Annotated[
        int, typer.Option(help="DR trials of the pick-side placements (pick poses are robust).")
    ] = 5,
    pick_placements: Annotated[
        int, typer.Option(help="Pick-side placements paired with the grasps, robust first.")
    ] = 20,
    grasp_cache: Annotated[
        Path | None,
        typer.Option(
            help=f"Grasp cache, where the pick side is cached (default: {GRASP_CACHE_FOLDER} "
            "beside the dataset folder)."
        ),
    ] = None,
    as_json: JsonOpt = False,
    data_dir: DataDirOpt = None,
    database_url: DatabaseUrlOpt = None,
) -> None:
    """Execute a QDGP dataset's pairs with a simulated Franka Panda: deployments.parquet.

    Each episode picks the object from a pick table (at one of its robust table-top
    poses, from a small pick-side job cached per object), carries it with a grasp
    valid at both ends and places it at a target placement, in MuJoCo and in Bullet
    with randomised physics. The file is written into the dataset folder (with a new
    card); outcomes: success, ik_failed, plan_failed, grasp_slipped, collision,
    placement_failed.

    Example: placeit deploy out/mug --n 20 --select robust --world mujoco
    """
    from placeit.schemas.deploy import DeployOptions
    from placeit.workers.deploy_folder import deploy_folder
    from placeit.workers.deploy_pick import PickSideMismatchError
    from placeit.workers.deploy_selection import NoUsablePairsError

    worlds: tuple[DeployWorld, ...] = tuple(world or DEPLOY_WORLDS)
    options = validated(
        DeployOptions,
        "deployment options",
        episodes=n,
        select=select,
        worlds=worlds,
        grasp_tries=grasp_tries,
        pick_budget=pick_budget,
        pick_dr_trials=pick_dr_trials,
        pick_placements=pick_placements,
    )
    chosen: DeploySelect = options.select
    folder, mesh_dir = dataset_folder(ident, data_dir, database_url)
    cache = grasp_cache or folder.resolve().parent / GRASP_CACHE_FOLDER
    with progress_bar() as bar:
        task = bar.add_task("episodes", total=n * len(worlds), info="")

        def on_episode(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        try:
            done = deploy_folder(
                folder, options, grasp_dir=cache, mesh_dir=mesh_dir, on_episode=on_episode
            )
        except (ValueError, FileNotFoundError, NoUsablePairsError, PickSideMismatchError) as exc:
            raise fail(str(exc)) from exc
    if as_json:
        print_json({"file": str(done.file.path), "select": chosen, "worlds": done.rates})
        return
    for name, rates in done.rates.items():
        console.print(
            f"{name}: {rates['episodes']} episodes, success {rates['success_rate']:.2f} "
            f"{rates['outcomes']}"
        )
    console.print(f"deployments: {done.file.path}")
