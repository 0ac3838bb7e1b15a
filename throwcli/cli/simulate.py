"""``throwcli simulate OUT``: synthetic stereo flights and a reference database."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from throwcli import config
from throwcli.cli.base import claim_output, console, guarded, progress
from throwcli.errors import UsageError


@guarded
def simulate_cmd(
    out: Path = typer.Argument(..., help="Output folder: gets flight_000/, flight_001/, ... and reference_db.csv."),
    flights: int = typer.Option(1, "--flights", help="Number of flights to render (0: database only)."),
    seed: int = typer.Option(0, "--seed", help="Seed of everything; the same seed writes the same bytes."),
    db_size: int = typer.Option(188, "--db-size", help="Trajectories in reference_db.csv (0: none)."),
    clutter: bool = typer.Option(True, "--clutter/--plain", help="Cluttered lab background or a plain wall."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", help="Keep at most this many frames per flight (the first in view)."),
    radius_profile: bool = typer.Option(False, "--radius-profile/--no-radius-profile", help="Write a thesis-style radius profile into flight.toml."),
) -> None:
    """Throw simulated tennis balls at the stereo rig and write flights in throwcli's formats."""
    if not 0 <= flights <= config.SIMULATE_MAX_FLIGHTS:
        raise UsageError(f"--flights must be between 0 and {config.SIMULATE_MAX_FLIGHTS} (SIMULATE_MAX_FLIGHTS); got {flights}")
    if not 0 <= db_size <= config.SIMULATE_MAX_DB_SIZE:
        raise UsageError(f"--db-size must be between 0 and {config.SIMULATE_MAX_DB_SIZE} (SIMULATE_MAX_DB_SIZE); got {db_size}")
    if seed < 0:
        raise UsageError(f"--seed must be >= 0; got {seed}")
    if max_frames is not None and not 2 <= max_frames <= config.SIMULATE_MAX_FRAMES:
        raise UsageError(f"--max-frames must be between 2 and {config.SIMULATE_MAX_FRAMES} (SIMULATE_MAX_FRAMES); got {max_frames}")
    if flights == 0 and db_size == 0:
        raise UsageError("nothing to do: --flights and --db-size are both 0")
    claim_output(out)  # exit 3 when OUT is a file, under a file, read-only or being written

    from throwcli.simulate import simulate

    t0 = time.perf_counter()
    with progress("simulate", staged=True) as bar:
        result = simulate(out, flights=flights, seed=seed, db_size=db_size, clutter=clutter, progress=bar.staged,
                          max_frames=max_frames, radius_profile=radius_profile)
    dt = time.perf_counter() - t0
    kind = "cluttered" if clutter else "plain"
    for folder, n in zip(result.flights, result.frames):
        console.print(f"{folder}: {n} frames ({kind} background)", highlight=False, soft_wrap=True)
    if result.db_path is not None:
        console.print(f"{result.db_path}: {db_size} reference trajectories", highlight=False, soft_wrap=True)
    console.print(f"simulated {len(result.flights)} flight(s) in {dt:.1f} s (seed {seed})", highlight=False, soft_wrap=True)
