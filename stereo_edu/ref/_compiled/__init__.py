"""Compiled loops (Numba) behind the ``impl="compiled"`` paths of :mod:`stereo_edu.ref`.

:mod:`.sgm` runs SGM's path recursion, :mod:`.sgm_vjp` the same recursion with each step's branch
recorded and the gradient sent back along it, and :mod:`.scanline` Mei et al.'s scanline optimisation;
:mod:`.cost` fills the census, AD and AD-Census volumes;
:mod:`.disparity` holds winner-take-all for either view and the map refinements (speckles, hole
filling, weighted median); :mod:`.cross` and :mod:`.guided` run cross-based aggregation and the
guided filter one disparity plane at a time; :mod:`.fused` runs AD-Census, SGM and winner-take-all
as one pass without volumes (:mod:`stereo_edu.ref.classical.fused`); :mod:`.windows` runs the learned windows
on SGM's volume and :mod:`.two_stream` the sum fusion of the two streams as one filter per pixel;
:mod:`.patchmatch` runs PatchMatch Stereo's propagation and refinement, and :mod:`.mei` the outlier
search, region voting and 16-direction interpolation of Mei et al.'s refinement.
The tests hold each equal to its NumPy twin, or the fused pass to the stages it replaces. The
modules of :mod:`stereo_edu.ref` import these only when a compiled path runs, so ``import
stereo_edu`` compiles nothing; the first call compiles (a few seconds) and caches the machine code
on disk (``__pycache__``), so later processes start at once.

Why Numba (a dependency, where the rest of :mod:`stereo_edu.ref` is NumPy): the loops here carry a
state from one pixel to the next (an SGM path, a scanline's last known disparity, a flood fill's
queue) or gather a window per pixel (a histogram), which NumPy can only write as a Python loop over
pixels or as many passes of the whole array through memory.
"""
