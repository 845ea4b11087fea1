// Building DOM nodes safely (text is always set as text, never parsed as HTML).

/** `h("td", {className: "x", dataset: {axis: "lat"}}, "text", childNode)` */
export function h(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(props)) {
    if (key === "dataset") Object.assign(node.dataset, value);
    else if (key in node) node[key] = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) {
    if (child !== null && child !== undefined) {
      node.append(child instanceof Node ? child : String(child));
    }
  }
  return node;
}

/** Set an element's text only when it changed (cheap to call at display rate). */
export function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
}
