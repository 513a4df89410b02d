"""The transfer bake with its LDPRT lobes: :class:`TransferRunner` (``prt.bake_transfer``,
``prt-bake --ldprt K``).

The shared :class:`addon.runner.BakeRunner` bakes the ``sh_transfer`` product; with
``ldprt_lobes = K > 0`` the LDPRT fit (:mod:`.fit`) follows the traced transfer before anything
is written, and both are written together (UV maps and tangent frames first: a failure there
writes nothing at all). A transfer baked again *without* LDPRT drops the objects' old lobes,
which were fitted to the previous transfer.
"""
from __future__ import annotations

import bpy

from ... import runner
from .. import sh_transfer
from . import fit as ldprt
from . import writer as ldprt_writer

LDPRT_SHARE = 0.05   # the LDPRT fit after the transfer (when asked for) fills the last 5 %


def settings_from_scene(scene, **overrides) -> dict:
    """The transfer's bake settings from ``scene.prt`` (:func:`addon.runner.settings_from_scene`)."""
    return runner.settings_from_scene(scene, sh_transfer.PRODUCT, **overrides)


class TransferRunner(runner.BakeRunner):
    """One transfer bake of ``receivers`` (names; None = the selection), with ``ldprt_lobes``
    LDPRT lobes fitted to it (0 = none)."""

    def __init__(self, context, receivers=None, settings: dict | None = None, log=None, ldprt_lobes: int = 0):
        super().__init__(context, sh_transfer.PRODUCT, receivers=receivers, settings=settings, log=log)
        # LDPRT lobes fitted to the fresh transfer before anything is written (0 = off)
        self.ldprt_settings = None
        self.fit_job = None
        if ldprt_lobes:
            self.ldprt_settings = ldprt.check_lobes(ldprt_lobes)
            if int(self.settings.get("order", 0)) < 2:
                raise ValueError(f"LDPRT needs a transfer of order >= 2 (order {self.settings.get('order')} "
                                 "has no direction to fit a lobe axis to): bake order 2 or more")

    def post_share(self) -> float:
        return LDPRT_SHARE if self.ldprt_settings is not None else 0.0

    def _post_steps(self, end):
        """What follows the traced transfer: the LDPRT fit (when asked for)."""
        if self.ldprt_settings is None or self.bake.result is None:
            return
        self.ldprt_fits = ldprt.bake_fit_inputs(self.inputs, self.bake.result)
        self.fit_job, fit = ldprt.fit_steps(self.ldprt_fits, self.ldprt_settings)
        try:
            for p in fit:
                stage = "done" if p.stage == "done" else "ldprt fit"
                yield p._replace(fraction=end + (1.0 - end) * p.fraction, stage=stage, rays_per_s=0.0)
        finally:
            fit.close()

    def cancel(self):
        if self.done and self.written:
            return
        if self.fit_job is not None:
            self.fit_job.cancel()
        super().cancel()

    def finish(self):
        """Write every receiver's transfer (and lobes); call once, after the bake completed."""
        if self.ldprt_settings is None:
            super().finish()
            self._drop_outdated_ldprt()
            return self.written
        if not self.done or self.bake.result is None:
            raise RuntimeError("the bake has not completed")
        if self.fit_job is None or self.fit_job.result is None:
            raise RuntimeError("the LDPRT fit has not completed")
        # UV maps and tangent frames first: a failure there writes nothing at all
        prepared = ldprt.prepare(self.ldprt_fits, self.log)
        super().finish()
        ldprt.commit([p for p in prepared if p.obj.name in self.written], self.fit_job.result,
                     self.ldprt_settings, self.log)
        return self.written

    def _drop_outdated_ldprt(self):
        """A transfer baked again without LDPRT: the objects' old lobes fit the previous
        transfer, so they go (the preview falls back to the transfer)."""
        w = ldprt_writer.WRITER
        for name in self.written:
            obj = bpy.data.objects.get(name)
            if obj is not None and w.metadata(obj) is not None:
                w.clear(obj)
                self.log.info(f"{name}: its LDPRT lobes were fitted to the previous transfer and were "
                              "removed (Fit LDPRT Lobes fits the new one)")
