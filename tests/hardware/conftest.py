"""The PLC program behind the simulator's ADS device: every test that takes ``plc_kind`` runs
against both the Python PLC (trusbot.sim.plc) and the Structured Text program of plc/
(trusbot.sim.st_plc), unless it names one with ``@pytest.mark.parametrize("plc_kind", [...])``."""

import pytest


@pytest.fixture(params=["python", "st"])
def plc_kind(request):
    if request.param == "st":
        pytest.importorskip("blark")
    return request.param
