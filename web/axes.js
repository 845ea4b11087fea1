// The couch axes, always in this order (IEC 61217 table top: lat = X, long = Y, vert = Z).
export const AXES = ["lat", "long", "vert"];
