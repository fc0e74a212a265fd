"""The field solver the scene's electric.method names, apart from the interface it returns so that neither
method module imports the module that imports it."""


from coupling.scene import typed


def make_field_solver(scene, quad, comm):
    """The FEM FieldSolver or the IgaFieldSolver, as electric.method says (each imports only its own libraries);
    scene: a Scene, or its resolved dict."""
    scene = typed(scene)
    if scene.electric.method == "iga":
        from coupling.fields.iga import IgaFieldSolver

        return IgaFieldSolver(scene, quad, comm)
    from coupling.fields.fem import FieldSolver

    return FieldSolver(scene, quad, comm)
