"""shapespace: explorable 2D mesh deformation spaces from pre-trained point-cloud generators.

The package mirrors the pipeline of "Explorable Mesh Deformation Subspaces from Unstructured 3D
Generative Models" (SIGGRAPH Asia 2023), one package per stage, each importing only the ones
below it (``tests/test_layers.py`` checks it; ``docs/architecture.md`` draws it):

- ``errors``, ``store``       one-line user errors; atomic files, npz/JSON, the stage table
- ``geometry``, ``meshes``    batched point-set kernels; loading and normalizing real meshes
- ``shapes``                  procedural shape families (the embedded default data)
- ``render``                  headless rendering: camera, rasterizer, figures, the 2D map
- ``generators``              the generator G: z -> (N, 3) point clouds with dense correspondence
- ``landmarks``               projection, distances, 2D embedding, geodesics, selection
- ``deform``                  the smoothing-TPS flow, latent paths and walks, switch points
- ``space``                   config, the stage table, FEM, Phi, the ``.space`` store, ``Space``, exports
- ``evaluation``, ``explorer``  the paper's experiments and report; the interactive web explorer
- ``testing``                 what the tests share with the benchmarks and scripts
- ``demo``, ``cli``           the main job on the embedded default; the command line
"""

__version__ = "0.1.0"
