"""The module contract (base.py), the built-in stages (detector.py, pose.py) and stages of one's
own, registered under the ``heedful.modules`` entry points (plugins.py): docs/extending.md."""
