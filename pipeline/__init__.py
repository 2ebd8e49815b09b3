"""ganhead-pipeline: GANHead head avatars to production assets (USD, glTF) with a validator."""

__version__ = "0.1.0"
