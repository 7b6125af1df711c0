// Feedback for every action: a toast (accepted / refused with the API's reason) and an activity log.
const MAX_LOG = 60;

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

export function toast(kind, message, { timeout } = {}) {
  const box = document.getElementById("toasts");
  const t = el("div", `toast ${kind}`);
  t.setAttribute("role", kind === "error" ? "alert" : "status");
  t.dataset.kind = kind;
  t.appendChild(el("div", "msg", message));
  const close = el("button", "", "×");
  close.setAttribute("aria-label", "Dismiss message");
  close.addEventListener("click", () => t.remove());
  t.appendChild(close);
  box.appendChild(t);
  while (box.children.length > 5) box.firstElementChild.remove();
  const ms = timeout ?? (kind === "error" ? 12000 : 5000);
  if (ms > 0) setTimeout(() => t.remove(), ms);
  logActivity(kind, message);
  return t;
}

export function logActivity(kind, message) {
  const list = document.getElementById("activity");
  if (!list) return;
  const li = el("li", kind, `${new Date().toLocaleTimeString([], { hour12: false })}  ${message}`);
  list.prepend(li);
  while (list.children.length > MAX_LOG) list.lastElementChild.remove();
}
