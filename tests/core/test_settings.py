"""The settings table: one source for defaults, validation and command-line options."""
import argparse
import dataclasses

import pytest

from core import products, settings, transfer


def test_dataclass_defaults_come_from_the_table():
    s = transfer.BakeSettings()
    for f in transfer.FIELDS:
        assert getattr(s, f.name) == f.default, f.name
    # every table field is a dataclass field and vice versa (keep_hit_records is API-only)
    names = {f.name for f in dataclasses.fields(transfer.BakeSettings)} - {"keep_hit_records"}
    assert names == {f.name for f in transfer.FIELDS}


def test_mode_bounces_rule_lives_in_validate():
    assert transfer.BakeSettings(mode="interreflected").validate().bounces == 1
    assert transfer.BakeSettings().validate().bounces == 0
    assert transfer.BakeSettings(mode=None, bounces=2).validate().mode == "interreflected"
    assert transfer.BakeSettings(mode=None).validate().mode == "shadowed"
    with pytest.raises(ValueError, match="needs mode 'interreflected'"):
        transfer.BakeSettings(bounces=2).validate()
    with pytest.raises(ValueError, match="needs bounces >= 1"):
        transfer.BakeSettings(mode="interreflected", bounces=0).validate()


def test_ranges_and_choices_from_the_table():
    with pytest.raises(ValueError, match="unknown mode"):
        transfer.BakeSettings(mode="glossy").validate()
    with pytest.raises(ValueError, match="bounces must be in 0..64"):
        transfer.BakeSettings(mode="interreflected", bounces=65).validate()
    with pytest.raises(ValueError, match="workers"):
        transfer.BakeSettings(workers=-1).validate()
    with pytest.raises(ValueError, match="integer"):
        transfer.BakeSettings(seed=1.5).validate()


def test_command_line_options_from_the_table():
    ap = argparse.ArgumentParser()
    settings.add_arguments(ap, transfer.FIELDS, keep_defaults=False)
    ns = ap.parse_args(["--bounces", "2", "--order", "4"])
    given = settings.from_namespace(ns, transfer.FIELDS)
    assert given == {"bounces": 2, "order": 4}
    s = transfer.settings_from_options(given)
    assert (s.mode, s.bounces, s.order, s.samples) == ("interreflected", 2, 4, 256)
    with pytest.raises(SystemExit):
        ap.parse_args(["--mode", "glossy"])
    cli_fields = {f.option for f in transfer.FIELDS if f.cli}
    assert "--chunk-rays" not in cli_fields and "--order" in cli_fields


def test_every_product_declares_its_contract():
    for kind in products.kinds():
        mod = products.get(kind)
        for name in products.REQUIRED:
            assert hasattr(mod, name), f"{kind}: missing {name}"
        assert mod.KIND == kind
        # the docstring documents every array and metadata key
        for key in list(mod.ARRAYS) + list(mod.METADATA_KEYS):
            assert f"``{key}``" in (mod.__doc__ or ""), f"{kind}: {key} undocumented in its docstring"
    with pytest.raises(ValueError, match="unknown bake product"):
        products.get("nope")


def test_validated_checks_once_and_again_after_a_change(monkeypatch):
    """core.settings.validated: a raw object is validated; the same object, unchanged, is not
    checked again (the job constructor's call on the runner's validated settings); a value
    changed afterwards is checked again, so a stale validation never lets a bad value through."""
    calls = []
    original = transfer.BakeSettings.validate

    def validate(self):
        calls.append(1)
        return original(self)

    monkeypatch.setattr(transfer.BakeSettings, "validate", validate)
    s = settings.validated(transfer.BakeSettings(mode="interreflected"))
    assert s.bounces == 1 and len(calls) == 1
    assert settings.validated(s) is s and len(calls) == 1
    s.bounces = 0
    with pytest.raises(ValueError, match="needs bounces >= 1"):
        settings.validated(s)
    assert len(calls) == 2
    # the mark is kept beside the object: equality and Type(**vars(s)) stay the dataclass's
    assert transfer.BakeSettings(**vars(s)) == s == transfer.BakeSettings(mode="interreflected", bounces=0)


def test_a_core_job_validates_raw_settings_and_trusts_validated_ones(monkeypatch):
    from tests.core import meshes

    calls = []
    original = transfer.BakeSettings.validate
    monkeypatch.setattr(transfer.BakeSettings, "validate", lambda self: calls.append(1) or original(self))
    v, f = meshes.grid(2, size=2.0)
    m = transfer.MeshInput("g", v, f)
    transfer.TransferBake([m], transfer.BakeSettings(order=2, samples=8))          # raw: the core API checks
    assert len(calls) == 1
    s = settings.validated(transfer.BakeSettings(order=2, samples=8))
    transfer.TransferBake([m], s)
    assert len(calls) == 2                                                          # built and checked once
    with pytest.raises(ValueError, match="order"):
        transfer.TransferBake([m], transfer.BakeSettings(order=0, samples=8))
