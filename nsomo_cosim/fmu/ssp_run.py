"""Any SSP 1.0 package of FMI 2.0 co-simulation FMUs, run in the compiled engine (:mod:`.engine`).

The package is read with fmpy's SSD parser: the components of a flat system (their FMU under the package,
their inline parameter sets), the connections between components, and the system's output connectors (the
signals to record; without any, every Real output connector of every component). The compiled engine then
steps the system with libcosim's fixed-step algorithm. What it does not take is refused by name: a nested
system, a parameter set in a separate ``.ssv`` file, a connection through a system input, a non-Real
connection.
"""

from __future__ import annotations

import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path

from .._files import check_input_file
from ..errors import InputError
from .block import read_fmu
from .engine import run_system

__all__ = ["read_ssp_system", "run_ssp", "extracted"]


def _value(p):
    if p.type == "Boolean":
        return 1.0 if str(p.value).strip().lower() in ("true", "1") else 0.0
    return float(p.value)


def read_ssp_system(package, folder) -> tuple[dict, list, list]:
    """``(simulators, connections, record)`` of the SSP ``package`` extracted into ``folder``, in
    :func:`.engine.run_system`'s terms."""
    from fmpy.ssp.ssd import read_ssd
    from lxml.etree import DocumentInvalid, XMLSyntaxError

    folder = Path(folder)
    try:
        ssd = read_ssd(str(package))
    except (XMLSyntaxError, DocumentInvalid) as exc:  # not XML
        raise InputError(f"{package}: SystemStructure.ssd is not valid SSP 1.0 ({exc})") from None
    except Exception as exc:  # fmpy's schema check raises a bare Exception, its findings on several lines
        if not str(exc).startswith("Failed to validate"):
            raise
        found = "; ".join(line.strip() for line in str(exc).splitlines()[1:])
        raise InputError(f"{package}: SystemStructure.ssd is not valid SSP 1.0: {found}") from None
    system = ssd.system
    simulators, descriptions = {}, {}
    for c in system.elements:
        if type(c).__name__ != "Component":
            raise InputError(f"SSP: element {c.name!r} is a {type(c).__name__}; only a flat system of FMU "
                             "components is run")
        params = {}
        for b in c.parameterBindings:
            if b.source:
                raise InputError(f"SSP: component {c.name!r} takes parameters from {b.source!r}; only inline "
                                 "parameter sets are supported")
            for ps in b.parameterValues:
                for p in ps.parameters:
                    params[(b.prefix or "") + p.name] = _value(p)
        fmu = folder / c.source
        if not fmu.is_file():
            raise FileNotFoundError(f"SSP: component {c.name!r}: {c.source} is not in the package")
        md = read_fmu(fmu, f"SSP component {c.name!r}'s {c.source}")
        variables = {v.name: v.causality for v in md.modelVariables}
        for k in c.connectors:  # a connector names a variable of the component's FMU, of its causality
            if k.name not in variables:
                raise InputError(f"SSP: component {c.name!r} declares connector {k.name!r}, which {c.source} has not")
        simulators[c.name] = (fmu, params)
        descriptions[c.name] = md
    connections, record = [], []
    for con in system.connections:
        if con.startElement is None:
            raise InputError(f"SSP: the connection into {con.endElement}.{con.endConnector} starts at a system "
                             "input; give the value as a parameter instead")
        if con.endElement is None:  # to a system output: a signal to record
            record.append((con.startElement, con.startConnector))
        else:
            connections.append(((con.startElement, con.startConnector), (con.endElement, con.endConnector)))
    for con in system.connections:  # both ends name a component and one of its connectors
        for elem, conn in ((con.startElement, con.startConnector), (con.endElement, con.endConnector)):
            if elem is None:
                continue
            if elem not in simulators:
                raise InputError(f"SSP: a connection names component {elem!r}, which the system has not "
                                 f"(components: {sorted(simulators)})")
            declared = {k.name for k in next(c for c in system.elements if c.name == elem).connectors}
            if conn not in declared:
                raise InputError(f"SSP: a connection names {elem}.{conn}, a connector {elem!r} does not declare")
    if not record:  # every Real output the package declares
        for c in system.elements:
            types = {v.name: v.type for v in descriptions[c.name].modelVariables}
            record += [(c.name, k.name) for k in c.connectors if k.kind == "output" and types.get(k.name) == "Real"]
    return simulators, connections, record


@contextmanager
def extracted(path):
    """The SSP package ``path`` extracted into a temporary folder (yielded as a Path; removed afterwards);
    refused by name when it is not a zip with ``SystemStructure.ssd``."""
    path = check_input_file(path, "SSP package")
    if not zipfile.is_zipfile(path):
        raise InputError(f"{path} is not an SSP package (a zip file with SystemStructure.ssd)")
    with tempfile.TemporaryDirectory(prefix="nsomo-ssp-") as tmp:
        with zipfile.ZipFile(path) as z:
            if "SystemStructure.ssd" not in z.namelist():
                raise InputError(f"{path} has no SystemStructure.ssd")
            z.extractall(tmp)
        yield Path(tmp)


def run_ssp(path, t_final: float, step: float, t0: float = 0.0) -> dict:
    """Run an SSP package (``.ssp`` file) in the compiled engine; returns :func:`.engine.run_system`'s result,
    keyed by ``(component, connector)``, plus ``t``."""
    with extracted(path) as tmp:
        simulators, connections, record = read_ssp_system(path, tmp)
        return run_system(simulators, connections, record, step, t_final, t0)
