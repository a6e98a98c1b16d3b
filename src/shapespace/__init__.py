"""shapespace: explorable 2D mesh deformation spaces from pre-trained point-cloud generators.

The package mirrors the pipeline of "Explorable Mesh Deformation Subspaces from Unstructured 3D
Generative Models" (SIGGRAPH Asia 2023), one module per stage:

- ``shapes``      procedural shape families (the embedded default data)
- ``meshes``      loading and normalizing real meshes
- ``geometry``    batched point-set kernels (sampling, FPS, Chamfer, EMD, correspondence distance)
- ``generators``  the generator G: z -> (N, 3) point clouds with dense correspondence
- ``render``      headless PNG rendering of meshes, point clouds and the 2D map
- ``projection``, ``embedding``, ``geodesics``, ``landmarks``, ``selection``  the landmark graph
- ``deform``, ``switching``  mesh deformation by flow advection, switch points
- ``fem``, ``phi``, ``space``, ``walks``  the exploration space and walks through it
- ``explorer``    the interactive web explorer
- ``evaluation``, ``classifier``  the paper's experiments
"""

__version__ = "0.1.0"
