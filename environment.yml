# conda env create -f environment.yml && conda activate stereo-edu
# (the Makefile's .venv is the other way in; both install the same packages)
name: stereo-edu
channels:
  - conda-forge
dependencies:
  - python=3.11
  - numpy
  - scipy
  - matplotlib
  - jupyter
  - scikit-image
  - pillow
  - tqdm
  - numba
  - pytest
  - nbval
  - ruff
  - pip
  - pip:
      - torch==2.13.0
      - opencv-python-headless
      - -e .
