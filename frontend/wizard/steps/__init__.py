"""The wizard's steps, one module each: a dataclass of the step's GUI handles built by the
module's ``build`` function, and the step's actions on the :class:`~frontend.wizard.app.Wizard`
(its API, state and scene)."""
