"""`mapless fmu` writes a valid FMU whose start values are the scenario's."""
import zipfile
import xml.etree.ElementTree as ET


from mapless.cli import main
from mapless.plant.scenario import load_scenario


def test_mapless_fmu_with_a_scenario(tmp_path, capsys):
    from fmpy.validation import validate_fmu

    out = tmp_path / "AUV.fmu"
    assert main(["fmu", "--out", str(out), "--scenario", "single-target"]) == 0
    assert validate_fmu(str(out)) == []
    with zipfile.ZipFile(out) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    starts = {sv.get("name"): sv[0].get("start") for sv in root.iter("ScalarVariable")}
    s = load_scenario("single-target")
    assert float(starts["initial_north"]) == s.start_north
    assert float(starts["initial_east"]) == s.start_east
    assert starts["obstacles"] == s.obstacles_string()
    assert starts["walls"] == "true"


def test_mapless_fmu_refuses_an_unknown_scenario(tmp_path, capsys):
    assert main(["fmu", "--out", str(tmp_path / "x.fmu"), "--scenario", "atlantis"]) == 2
    err = capsys.readouterr().err
    assert "atlantis" in err and "training" in err
