# conda users: `conda env create -f environment.yml && conda activate replication`
# The same pins as pyproject.toml; SUMO comes from PyPI (eclipse-sumo, libsumo).
name: replication
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - numpy>=1.26
  - pandas>=2.1
  - scipy>=1.15
  - statsmodels>=0.14
  - matplotlib>=3.8
  - jupyter
  - ipykernel
  - papermill>=2.5
  - nbval>=0.11
  - tqdm>=4.66
  - pytest>=8
  - pytest-xdist>=3.8
  - ruff>=0.5
  - hypothesis>=6.100
  - import-linter>=2.1
  - pip:
      - torch==2.13.0
      - gymnasium>=1.0
      - eclipse-sumo==1.28.0
      - libsumo==1.28.0
      - sumolib==1.28.0
      - stable-baselines3==2.9.2
      - optuna>=5.0
      - cmaes>=0.11
      - rliable>=1.2
      - -e .
