"""The 4D viewer (``drops view``) and the offline 4D recording, on viser: :mod:`.data` reads a published results
folder, :mod:`.geometry` turns it into arrays (splats at a frame, track polylines, frustums), :mod:`.scene` puts
them on a viser scene, :mod:`.server` adds the GUI and playback, :mod:`.recording` writes ``viewer.html``;
:mod:`.browser` drives the viewer in headless Chromium (its end-to-end test, bench/viewer.py)."""
