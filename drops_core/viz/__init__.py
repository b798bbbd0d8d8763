"""Visual outputs: MP4 writing, orbit cameras/videos, 3D-track overlays, the self-contained HTML report."""
