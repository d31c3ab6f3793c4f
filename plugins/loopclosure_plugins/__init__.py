"""First-party loopclosure plugins; each module is registered through the ``loopclosure`` entry points."""
