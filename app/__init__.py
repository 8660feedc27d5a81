"""The browser lab (installed as mixerlab.app): a viser page on a mixerlab Controller.

`app.server.LabServer` draws what the controller publishes and sends the page's controls to it;
`app.meshes` builds the drawn shell and impeller from the geometry the physics uses. The app never
launches a kernel, and imports only `mixerlab.lab` (docs/ARCHITECTURE.md; `tests/test_layers.py` checks it).
"""
