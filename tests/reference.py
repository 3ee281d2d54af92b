"""An independent NumPy float64 evaluation of gl-lighting.md, for closed-form tests."""

import numpy as np


def normalize(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def gl_colour(P, n, material, lights, global_ambient, local_viewer=False, specular="blinn"):
    """RGBA (N, 4) at eye-space points P (N, 3) with normals n (N, 3); lights in eye space.

    `material` and each light are dicts of floats/lists, as in a scene file.
    """
    P, n = np.asarray(P, float), normalize(np.asarray(n, float))
    m = {k: np.asarray(v, float) for k, v in material.items()}
    c = m["emission"][:3] + m["ambient"][:3] * np.asarray(global_ambient, float)[:3]
    c = np.broadcast_to(c, P.shape).copy()
    E = normalize(-P) if local_viewer else np.broadcast_to([0.0, 0.0, 1.0], P.shape)
    for l in lights:
        pos = np.asarray(l["position"], float)
        if pos[3] == 0:
            L = np.broadcast_to(normalize(pos[:3]), P.shape)
            att = np.ones(len(P))
            spot = np.ones(len(P))
        else:
            d = pos[:3] / pos[3] - P
            dist = np.linalg.norm(d, axis=-1)
            L = normalize(d)
            att = 1.0 / (l["constant_attenuation"] + l["linear_attenuation"] * dist
                         + l["quadratic_attenuation"] * dist ** 2)
            if l["spot_cutoff"] == 180:
                spot = np.ones(len(P))
            else:
                x = np.sum(-L * normalize(np.asarray(l["spot_direction"], float)), axis=-1)
                inside = x >= np.cos(np.radians(l["spot_cutoff"]))
                spot = np.where(inside, np.where(l["spot_exponent"] == 0, 1.0,
                                                 np.maximum(x, 0) ** l["spot_exponent"]), 0.0)
        nl = np.sum(n * L, axis=-1)
        if specular == "blinn":
            cs = np.sum(n * normalize(L + E), axis=-1)
        else:
            cs = np.sum(E * (2 * nl[:, None] * n - L), axis=-1)
        s = m["shininess"]
        spec = np.where(nl > 0, 1.0 if s == 0 else np.maximum(cs, 0) ** s, 0.0)
        term = (m["ambient"][:3] * np.asarray(l["ambient"][:3])
                + np.maximum(nl, 0)[:, None] * m["diffuse"][:3] * np.asarray(l["diffuse"][:3])
                + spec[:, None] * m["specular"][:3] * np.asarray(l["specular"][:3]))
        c += (att * spot)[:, None] * term
    rgba = np.concatenate([c, np.full((len(P), 1), m["diffuse"][3])], axis=1)
    return np.clip(rgba, 0, 1)
