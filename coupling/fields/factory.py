"""The field solver the scene's electric.method names, apart from the interface it returns so that neither
method module imports the module that imports it."""


def make_field_solver(scene: dict, quad, comm):
    """The FEM FieldSolver or the IgaFieldSolver, as electric.method says (each imports only its own libraries)."""
    if scene["electric"].get("method", "fem") == "iga":
        from coupling.fields.iga import IgaFieldSolver

        return IgaFieldSolver(scene, quad, comm)
    from coupling.fields.fem import FieldSolver

    return FieldSolver(scene, quad, comm)
