"""The robot's PLC program (``plc/``, IEC 61131-3 Structured Text) parsed and run in Python.

:mod:`~trusbot.st.source` parses the TwinCAT files with blark; :mod:`~trusbot.st.compiler`
turns them into Python; :mod:`~trusbot.st.runtime` runs them against NC axes through the
Tc2_MC2 blocks of :mod:`~trusbot.st.tc2_mc2`. :class:`trusbot.sim.st_plc.StPlc` serves the
result over ADS on the twin's drives (``trusbot sim --plc st``).
"""
