"""The wheel carries the files of data/ that the default methods need, as stereo_edu/assets/.

Everything else is in pyproject.toml.  The list is ``stereo_edu.paths.WHEEL_FILES`` (a test holds
the two equal and looks inside a built wheel); an editable install reads data/ of the clone.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

WHEEL_FILES = ("checkpoints/two_stream_long_wise.pt", "checkpoints/census_windows.pt",
               "checkpoints/ad_census_windows.pt", "checkpoints/sgm_windows.pt",
               "checkpoints/sgm_penalties.pt", "checkpoints/band.pt", "samples/**/*")


class BuildWithData(build_py):
    def run(self):
        super().run()
        if self.editable_mode:
            return
        data = Path(__file__).resolve().parent / "data"
        target = Path(self.build_lib) / "stereo_edu" / "assets"
        for pattern in WHEEL_FILES:
            files = [p for p in data.glob(pattern) if p.is_file()]
            if not files:
                raise SystemExit(f"setup.py: data/{pattern} matches no file; the wheel needs it")
            for source in files:
                dest = target / source.relative_to(data)
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(source, dest)


setup(cmdclass={"build_py": BuildWithData})
