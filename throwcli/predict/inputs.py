"""What a flight's settings mean for prediction: the checks shared by ``predict`` and ``batch``
(the frame rate, the catch zone)."""

from __future__ import annotations

from pathlib import Path

from throwcli import config
from throwcli.config import PredictParams
from throwcli.errors import InputError, ParameterError


def flight_fps(settings, toml: Path) -> float:
    """A flight's frame rate, where prediction can work at it (else the flight is to blame).

    Parameters
    ----------
    settings : FlightSettings
        The flight's settings (``fps``).
    toml : Path
        The flight.toml the rate came from, for the message.

    Raises
    ------
    InputError
        ``fps`` outside :data:`throwcli.config.PREDICT_FPS_RANGE` (exit 3, naming the key).
    """
    lo, hi = config.PREDICT_FPS_RANGE
    if not lo <= settings.fps <= hi:
        raise InputError(toml, f"fps = {settings.fps:g} is outside the rates prediction works at ({lo:g} to {hi:g} fps, config.PREDICT_FPS_RANGE)", where="key fps")
    return settings.fps


def predict_params(options: dict, settings, toml: Path | None) -> PredictParams:
    """The prediction parameters of one flight: the options, with the catch zone taken from the
    options where they give it, else from the flight's settings, else the default
    (:data:`throwcli.config.CATCH_ZONE_CENTRE`, :data:`~throwcli.config.CATCH_ZONE_RADIUS`).

    Parameters
    ----------
    options : dict
        :class:`~throwcli.config.PredictParams` fields; ``catch_centre`` / ``catch_radius``
        absent or None where the options give none.
    settings : FlightSettings or None
        The flight's settings (``catch_centre``, ``catch_radius``; None: no flight borrowed).
    toml : Path or None
        The flight.toml the settings came from, for the message.

    Returns
    -------
    PredictParams
        Validated.

    Raises
    ------
    InputError
        The flight's catch zone is invalid (exit 3, naming the flight.toml and the key).
    ParameterError
        An option is invalid (the caller maps it to its flag).
    """
    opts = {k: v for k, v in options.items() if k not in ("catch_centre", "catch_radius")}
    centre, radius = options.get("catch_centre"), options.get("catch_radius")
    c_flight = settings.catch_centre if settings is not None else None
    r_flight = settings.catch_radius if settings is not None else None
    try:
        return PredictParams(**opts, catch_centre=tuple(centre) if centre is not None else (c_flight or config.CATCH_ZONE_CENTRE),
                             catch_radius=radius if radius is not None else (r_flight or config.CATCH_ZONE_RADIUS)).validate()
    except ParameterError as exc:
        # a zone value the options did not give came from the flight: flight.toml is to blame
        from_flight = {"catch_centre": centre is None, "catch_radius": radius is None}
        if toml is not None and from_flight.get(exc.param, False):
            raise InputError(toml, exc.problem, where=f"key catch_zone.{exc.param.removeprefix('catch_')}") from None
        raise
