"""Another importer, written against the FMI 2.0 C API alone, gets the same trajectory as fmpy."""
import os
import shutil
import subprocess
import zipfile
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mapless.plant.fmu import FmuPlant

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs a C compiler")
def test_a_plain_c_importer_gets_the_same_trajectory_as_fmpy(fmu_path, tmp_path):
    import fmpy

    headers = os.path.join(os.path.dirname(fmpy.__file__), "c-code")
    exe = tmp_path / "importer"
    subprocess.run(["gcc", "-O1", "-o", str(exe), os.path.join(HERE, "data", "minimal_importer.c"),
                    f"-I{headers}", "-ldl"], check=True)
    with zipfile.ZipFile(fmu_path) as z:
        z.extractall(tmp_path / "fmu")
        root = ET.fromstring(z.read("modelDescription.xml"))
    vr = {sv.get("name"): sv.get("valueReference") for sv in root.iter("ScalarVariable")}
    binary = tmp_path / "fmu" / "binaries" / "linux64" / "mapless_auv.so"
    steps = 120
    resources = (tmp_path / "fmu" / "resources").as_uri()
    r = subprocess.run([str(exe), str(binary), root.get("guid"), resources, vr["surge_cmd"], vr["yaw_cmd"], vr["north"],
                        vr["east"], vr["psi"], str(steps), "0.5"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    theirs = np.array([[float(x) for x in line.split()] for line in r.stdout.splitlines()])

    ours = []
    with FmuPlant(fmu_path) as f:
        for k in range(steps):
            f.set_inputs(surge_cmd=0.9, yaw_cmd=0.6 if (k // 20) % 2 else -0.6)
            f.step(0.5)
            o = f.outputs()
            ours.append([o["north"], o["east"], o["psi"]])
    np.testing.assert_array_equal(theirs, np.array(ours))
    assert np.ptp(theirs[:, 1]) > 20  # it really slalomed
