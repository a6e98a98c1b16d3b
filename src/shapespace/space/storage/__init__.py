"""The ``.space`` on disk: its typed manifest, the directory that alone knows its file names,
the check of its arrays against the manifest, and the records of its inputs (the generator and
the landmark meshes: checks, hashes).

- ``manifest``   ``Manifest``: the typed ``manifest.json``, checked and upgraded when read
- ``directory``  ``SpaceDir``: the ``.space`` directory and its update area
- ``checks``     the stored arrays against the manifest
- ``inputs``     the generator and the landmark meshes: checks, hashes, records
"""
