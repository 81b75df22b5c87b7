# An object visible from the agent's viewpoint (navq_core.agent.inputs.ObjectInput plus its name).
string id                    # object id (REVERIE objId as a string); the Decision names it when grounding
string name                  # the object's name, e.g. "kitchen sink" (for people and logs)
float32[] feature            # (dim,) encoded name or visual feature; dim = Observation.dim
float64 heading              # rad, absolute direction from the viewpoint (MP3D convention)
float64 elevation            # rad
float64 size                 # normalised 2D box area in its best view (0 when unknown)
