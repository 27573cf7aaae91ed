"""The AUV in OSP's co-simulation engine (libcosim, through libcosimpy): `mapless cosim`.

mapless.cosim.current   the tidal-current source FMU (C model in plant/envsrc)
mapless.cosim.system    the system folder: OspSystemStructure.xml, LogConfig.xml and the FMUs
mapless.cosim.run       runs a system folder with libcosim and writes its CSV output
mapless.cosim.cli       the `mapless cosim build` and `mapless cosim run` subcommands

Design and measurements: docs/cosim.md.
"""
