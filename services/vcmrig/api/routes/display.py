"""``/api/display``: the display-unit choice ([display] units) and the unit table of
:mod:`vcmrig.units`, for the dashboard. Every other route stays SI."""

from __future__ import annotations

from fastapi import APIRouter

from vcmrig import units
from vcmrig.api.deps import ReadAuth, SettingsDep
from vcmrig.api.schemas import DisplayOut

router = APIRouter(prefix="/api/display", tags=["display"])


@router.get("", response_model=DisplayOut, dependencies=[ReadAuth])
async def display(settings: SettingsDep) -> DisplayOut:
    """The configured display units (the dashboard's first choice; its toggle is per browser)
    and, per quantity kind, the unit and the factor from SI of each system."""
    return DisplayOut(
        units=settings.display.units, systems=list(units.SYSTEMS), table=units.table()
    )
