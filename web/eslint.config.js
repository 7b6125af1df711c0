// ESLint flat config of the dashboard: `make lint-js` (= cd web && npx eslint .), also a
// pre-commit hook. It imports nothing, so that eslint is the one package it needs (npx fetches
// it; web/package.json stays the build's): the rules are eslint 9's "recommended" set written
// out, the globals the ones of the browser (src/js) and of node (build.mjs, test/) the code uses.

const RECOMMENDED = [
  "constructor-super",
  "for-direction",
  "getter-return",
  "no-async-promise-executor",
  "no-case-declarations",
  "no-class-assign",
  "no-compare-neg-zero",
  "no-cond-assign",
  "no-const-assign",
  "no-constant-binary-expression",
  "no-constant-condition",
  "no-control-regex",
  "no-debugger",
  "no-delete-var",
  "no-dupe-args",
  "no-dupe-class-members",
  "no-dupe-else-if",
  "no-dupe-keys",
  "no-duplicate-case",
  "no-empty",
  "no-empty-character-class",
  "no-empty-pattern",
  "no-empty-static-block",
  "no-ex-assign",
  "no-extra-boolean-cast",
  "no-fallthrough",
  "no-func-assign",
  "no-global-assign",
  "no-import-assign",
  "no-invalid-regexp",
  "no-irregular-whitespace",
  "no-loss-of-precision",
  "no-misleading-character-class",
  "no-new-native-nonconstructor",
  "no-nonoctal-decimal-escape",
  "no-obj-calls",
  "no-octal",
  "no-prototype-builtins",
  "no-redeclare",
  "no-regex-spaces",
  "no-self-assign",
  "no-setter-return",
  "no-shadow-restricted-names",
  "no-sparse-arrays",
  "no-this-before-super",
  "no-undef",
  "no-unexpected-multiline",
  "no-unreachable",
  "no-unsafe-finally",
  "no-unsafe-negation",
  "no-unsafe-optional-chaining",
  "no-unused-labels",
  "no-unused-private-class-members",
  "no-unused-vars",
  "no-useless-backreference",
  "no-useless-catch",
  "no-useless-escape",
  "no-with",
  "require-yield",
  "use-isnan",
  "valid-typeof",
];

const readonly = (names) => Object.fromEntries(names.map((n) => [n, "readonly"]));

const COMMON = ["console", "setTimeout", "clearTimeout", "setInterval", "clearInterval", "URL"];

const BROWSER = readonly([
  ...COMMON,
  "AbortController",
  "Blob",
  "IntersectionObserver",
  "ResizeObserver",
  "URLSearchParams",
  "WebSocket",
  "cancelAnimationFrame",
  "devicePixelRatio",
  "document",
  "fetch",
  "localStorage",
  "performance",
  "requestAnimationFrame",
  "sessionStorage",
  "window",
]);

const NODE = readonly([...COMMON, "process"]);

const rules = Object.fromEntries(RECOMMENDED.map((rule) => [rule, "error"]));

export default [
  { ignores: ["dist/", "node_modules/"] },
  { linterOptions: { reportUnusedDisableDirectives: "error" } },
  {
    files: ["src/js/**/*.js"],
    languageOptions: { ecmaVersion: "latest", sourceType: "module", globals: BROWSER },
    rules,
  },
  {
    files: ["build.mjs", "test/**/*.mjs", "eslint.config.js"],
    languageOptions: { ecmaVersion: "latest", sourceType: "module", globals: NODE },
    rules,
  },
];
