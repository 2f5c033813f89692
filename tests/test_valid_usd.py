"""The encoded layer passes every registered OpenUSD validator, as the bundled scene does."""

from pathlib import Path

import pytest
from pxr import Usd, UsdGeom, UsdValidation  # noqa: E402, I001

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from tests.conftest import TABLE


def validation_errors(path: Path) -> list[str]:
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) > 10  # the registry is really loaded
    errors = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors]


def test_bundled_scene_passes_the_validators():  # the control
    assert validation_errors(TABLE) == []


@pytest.mark.parametrize("camera", [None, "auto"])
def test_encoded_layer_passes_every_validator(tmp_path, camera):
    out = tmp_path / "enc.usda"
    encode_scene(EncodeConfig(scene=TABLE, output=out, frames="1,61", resolution=(96, 54), camera=camera))
    assert validation_errors(out) == []
    enc, src = Usd.Stage.Open(str(out)), Usd.Stage.Open(str(TABLE))
    assert enc.GetRootLayer().defaultPrim == src.GetRootLayer().defaultPrim == "Table"
    assert UsdGeom.GetStageMetersPerUnit(enc) == UsdGeom.GetStageMetersPerUnit(src)
    assert UsdGeom.GetStageUpAxis(enc) == UsdGeom.GetStageUpAxis(src)


def test_source_without_metadata_still_gives_a_valid_layer(tmp_path):
    src = tmp_path / "bare.usda"
    src.write_text("""#usda 1.0
def Xform "World" {
    def Camera "Cam"
    {
        double3 xformOp:translate = (0, 0, 8)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def Cube "Box"
    {
        double size = 1
    }
}
""")
    assert any("MissingDefaultPrim" in e for e in validation_errors(src))  # the source itself fails
    out = tmp_path / "enc.usda"
    encode_scene(EncodeConfig(scene=src, output=out, resolution=(32, 32)))
    assert validation_errors(out) == []
    stage = Usd.Stage.Open(str(out))
    # USD's own fallbacks, now authored: the stage means what the source meant
    assert stage.GetRootLayer().defaultPrim == "World"
    assert UsdGeom.GetStageMetersPerUnit(stage) == UsdGeom.GetStageMetersPerUnit(Usd.Stage.Open(str(src))) == 0.01
    assert UsdGeom.GetStageUpAxis(stage) == "Y"
